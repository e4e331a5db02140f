"""handbus: a driver stack for force-controlled robot hands on CAN.

One import name, one subpackage per concern (layers, imports only downward, checked by
import-linter): the bus layer (`bus`, `protocol`, `rig_file`, `rig_catalog`), `devices`
(drivers), `controllers` (control laws and the loop runtime), `calibration`, `recording`,
`mqtt_broker`, `daemon` (the hand-daemon service), `experiments`, `handctl` (operator tools),
`firmware_sim` (the emulated rig, below the wire) and `rig_validation` (test tooling).
Importing `handbus` itself imports none of them.
"""

__version__ = "0.1.0"
