"""controllers: control laws from the papers and the control-loop runtime. No I/O of their own:
they see devices only through the typed interfaces of `handbus.devices.interfaces`."""
