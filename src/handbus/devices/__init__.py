"""devices: asyncio drivers for the nodes of a hand rig (servo amp, F/T board, tactile array,
ball-screw table) and the rig that owns them. Typed SI-unit interfaces; no frame leaves here."""
