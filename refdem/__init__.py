"""refdem: a reference DEM and contact-network toolkit for slow, dense granular flows (2D disks).

Teaching and verification through a small API::

    import refdem
    scene = refdem.load_scene("scene.toml")      # or refdem.default_scene()
    sim = refdem.Simulation(scene)
    sim.run(1000)
    sim.state.position, sim.contacts.i, sim.contacts.overlap
"""

__version__ = "0.1.0"

from .errors import InputError, SimulationError  # noqa: E402
from .scene import Scene, load_scene, scene_from_dict, scene_from_text  # noqa: E402
from .simulate import Simulation  # noqa: E402
from .state import State  # noqa: E402

__all__ = ["InputError", "SimulationError", "Scene", "Simulation", "State", "load_scene", "scene_from_dict",
           "scene_from_text", "__version__"]
