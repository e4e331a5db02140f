"""Benchmarks and long runs of the whole stack that need the top layer (controllers over the
drivers over a socket to the emulator): `handctl bench`."""
