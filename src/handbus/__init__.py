"""handbus: the bus layer of the handbus stack.

Opening python-can channels, the asyncio frame pump, counters, protocol definitions
(DBC, EDS) with their precompiled codecs, and the rig description. Layers above
(`devices`, `controllers`) never see a python-can interface.
"""

__version__ = "0.1.0"
