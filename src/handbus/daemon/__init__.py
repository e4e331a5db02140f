"""hand-daemon, the service that owns a rig and serves the MQTT API (docs/mqtt_api.md).

- `state_machine`: offline/ready/armed/running/fault/estop and what each allows.
- `commands`: one handler per API command, parameters checked before anything moves.
- `controllers`: the controllers the daemon can select (first paper's laws) and the jog.
- `telemetry`: decimated per-device samples with seq and rig time, the bus and loop figures.
- `events`: device faults, EMCY, bus errors, overruns, recorder behind.
- `mqtt_link`: the aiomqtt session: will, retained status, reconnect, bounded queues.
- `sim_child`: the `hand-sim` child process of --sim.
- `systemd`: sd_notify (READY, WATCHDOG, STOPPING).
- `daemon`: the wiring, start to clean stop.
- `bench`: `python -m handbus.daemon.bench`, round trip and telemetry figures.
"""
