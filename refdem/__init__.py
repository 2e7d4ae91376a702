"""refdem: a reference DEM and contact-network toolkit for slow, dense granular flows (2D disks).

Teaching and verification through a small API::

    import refdem
    scene = refdem.load_scene("scene.toml")      # or refdem.default_scene()
    sim = refdem.Simulation(scene)
    sim.run(1000)
    sim.state.position, sim.contacts.i, sim.contacts.overlap
"""

__version__ = "0.1.0"

from refdem.errors import InputError, SimulationError  # noqa: E402
from refdem.io.scene import Scene, load_scene, scene_from_dict, scene_from_text  # noqa: E402
from refdem.engine.simulate import Simulation  # noqa: E402
from refdem.engine.state import State  # noqa: E402


def default_scene() -> Scene:
    """The built-in default scene of ``refdem run`` (a 500-disk shear cell, see docs/shear_cell.md).

    >>> scene = default_scene()
    >>> scene.name, scene.walls is not None, int((scene.initial.wall == 0).sum())
    ('demo-shear-cell', True, 500)
    """
    from refdem.cli.main import default_scene_path

    return load_scene(default_scene_path())

__all__ = ["InputError", "SimulationError", "Scene", "Simulation", "State", "default_scene", "load_scene",
           "scene_from_dict", "scene_from_text", "__version__"]
