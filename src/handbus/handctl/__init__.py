"""handctl: the operator's command-line tools (one module per command in `commands/`), their
helpers (`tools/`), the jog (`jog/`) and the benchmark runners (`bench/`). A client of the
daemon's MQTT API, or of the bus itself with --direct."""
