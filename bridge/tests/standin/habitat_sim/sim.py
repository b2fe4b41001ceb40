"""Stand-in for `habitat_sim.sim` (habitat-sim 0.2.5 `src_python/habitat_sim/sim.py`):
`SimulatorConfiguration`, bound in `src/esp/bindings/SimBindings.cpp`."""

from __future__ import annotations


class SimulatorConfiguration:
    """`habitat_sim.SimulatorConfiguration` (the fields the bridge and 3D-Mem set, with the
    real defaults)."""

    def __init__(self) -> None:
        self.scene_id = ""
        self.scene_dataset_config_file = "default"
        self.random_seed = 0
        self.default_agent_id = 0
        self.gpu_device_id = 0
        self.allow_sliding = True
        self.create_renderer = True
        self.frustum_culling = True
        self.enable_physics = False
        self.load_semantic_mesh = False
        self.requires_textures = True
        self.use_semantic_textures = True
