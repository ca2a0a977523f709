"""fsglove-exporters: the FSGlove SDK's exporter plugins and the replay source (public plugin API only).

- ``mcap_writer`` / ``mcap_reader``: MCAP for Foxglove and lossless recordings, read back with damage reports.
- ``bvh``: BVH for Blender and DCC tools.
- ``openvr``: OpenVR-style 31-bone skeleton JSON / JSON Lines.
- ``replay``: the ``replay`` source (``--source replay:take.mcap``).
- ``simdata``: glove frames straight from the simulator for tests and benchmarks.
"""

__version__ = "0.1.0"
