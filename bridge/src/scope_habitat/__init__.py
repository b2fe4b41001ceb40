"""scope_habitat: the Python side of the SCOPE-rs habitat-sim bridge.

`python -m scope_habitat serve --service PREFIX` owns one `habitat_sim.Simulator` (habitat-sim
0.2.5, imported at run time) and serves it over iceoryx2: control requests on `PREFIX/ctl`,
frames, zero-copy, on `PREFIX/frames`. :mod:`scope_habitat.client` talks to it from Python;
:mod:`scope_habitat.protocol` holds the wire format the Rust side shares.
"""

__version__ = "0.1.0"
