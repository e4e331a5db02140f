"""firmware_sim: emulated node firmware speaking the hand bus wire protocol from the device
side, and the MuJoCo world they are bound to. Runs below the wire: it shares the protocol
definitions in handbus.protocol, never the drivers."""
