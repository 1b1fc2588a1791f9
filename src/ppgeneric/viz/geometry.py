"""Meshcat objects for a robot's visual geometry, built by Pinocchio's own meshcat converters.

``pinocchio.visualize.meshcat_visualizer`` does the conversion: primitives
(box, sphere, capsule, cylinder, cone, ellipsoid, planes) with
``MeshcatVisualizer.loadPrimitive``, coal triangle meshes with ``loadMesh``,
Collada files with their own materials and textures with ``DaeMeshGeometry``,
and the background with ``setBackgroundColor``. ppgeneric adds what those do
not do:

- every file is checked first by :class:`~ppgeneric.viz.files.RobotFiles`
  (mesh and textures inside the robot's tree, images only). Pinocchio's
  ``DaeMeshGeometry`` reads every ``<init_from>`` it finds; it is given a
  texture *cache* that claims to hold every name except the approved ones,
  so it reads only those (a claimed name gets an empty resource);
- colours are rounded, not truncated, to three.js' ``0xRRGGBB``, and the
  ghost's transparent material does not write depth;
- a mesh file's scale is the object's own matrix, so the nodes carry
  Pinocchio's placements unscaled;
- a mesh drawn in one colour (an STL or OBJ file, or a Collada file whose
  URDF material overrides its own) is sent as Pinocchio's triangles
  (``loadMesh`` of the coal mesh read from that file), not as the file: the
  same look at about a quarter of the bytes (z1: 29 MB page -> 7 MB). Only
  a Collada file shown with its own materials and textures is embedded whole.
"""

from __future__ import annotations

import warnings
import xml.etree.ElementTree as ElementTree
from pathlib import Path
from typing import Sequence

import numpy as np
import pinocchio as pin

from .files import RefusedFileWarning, RobotFiles


def pinocchio_meshcat():
    """``pinocchio.visualize.meshcat_visualizer`` (imports meshcat) without pyzmq's DeprecationWarning.

    Loaded without running ``pinocchio/visualize/__init__.py``, which imports every
    visualizer: its viser one imports trimesh and scipy.spatial (about 2-4 s), which
    no page or viewer here uses (issue 18). See :func:`_meshcat_visualizer_alone`.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import meshcat.servers.zmqserver  # noqa: F401

        return _meshcat_visualizer_alone()


def _meshcat_visualizer_alone():
    """``pinocchio.visualize.meshcat_visualizer`` with the package ``pinocchio.visualize`` standing in as a bare module.

    The stand-in has the package's ``__path__`` and the one name the module takes from
    it (``BaseVisualizer``, from ``base_visualizer``); it is removed again afterwards, so a
    later ``import pinocchio.visualize`` runs the real ``__init__``, which finds both
    submodules already loaded (the same classes). If the package is already imported, it is used.
    """
    import importlib
    import importlib.util
    import sys
    import types

    name = "pinocchio.visualize"
    if name in sys.modules or f"{name}.meshcat_visualizer" in sys.modules:
        return importlib.import_module(f"{name}.meshcat_visualizer")
    spec = importlib.util.find_spec(name)
    if spec is None or not spec.submodule_search_locations:
        return importlib.import_module(f"{name}.meshcat_visualizer")
    stand_in = types.ModuleType(name)
    stand_in.__path__ = list(spec.submodule_search_locations)
    stand_in.__package__ = name
    sys.modules[name] = stand_in
    try:
        stand_in.BaseVisualizer = importlib.import_module(f"{name}.base_visualizer").BaseVisualizer
        return importlib.import_module(f"{name}.meshcat_visualizer")
    finally:
        if sys.modules.get(name) is stand_in:
            del sys.modules[name]


def hex_color(rgb: Sequence[float]) -> int:
    """Colour (rgb in [0, 1]) as three.js' 0xRRGGBB, rounded."""
    r, g, b = (int(round(255 * float(np.clip(c, 0.0, 1.0)))) for c in rgb[:3])
    return (r << 16) | (g << 8) | b


def material(rgba: Sequence[float], opacity: float | None = None, ghost: bool = False):
    """Return a Phong material of colour ``rgba`` (opacity from ``rgba[3]`` unless given)."""
    import meshcat.geometry as mg

    alpha = float(rgba[3]) if opacity is None and len(rgba) > 3 else (1.0 if opacity is None else opacity)
    extra = {"depthWrite": False} if ghost else {}
    return mg.MeshPhongMaterial(color=hex_color(rgba), opacity=alpha, transparent=alpha < 1.0, **extra)


def _scaled(geometry, scale: np.ndarray):
    """Give a meshcat geometry the intrinsic scale ``diag(scale)`` (diagonal: row or column order alike)."""
    m = np.diag(np.append(np.asarray(scale, dtype=float), 1.0))
    geometry.intrinsic_transform = lambda: m
    return geometry


class _OnlyApproved:
    """A texture cache for Pinocchio's ``DaeMeshGeometry`` that holds every name but the approved ones.

    ``DaeMeshGeometry`` skips (gives an empty resource to) any image ``in``
    its cache and reads the others, so with this cache it reads only
    ``approved`` (the ``Path`` of each name exactly as it builds them).
    """

    def __init__(self, approved: set[Path]) -> None:
        self.approved = approved

    def __contains__(self, path) -> bool:
        return path not in self.approved

    def add(self, path) -> None:
        pass


def _collada_images(path: Path) -> list[str | None]:
    """Return the ``<init_from>`` names under every ``<library_images>`` of a Collada file (any namespace)."""
    names: list[str | None] = []
    for lib in ElementTree.parse(path).getroot().iter():
        if isinstance(lib.tag, str) and lib.tag.rsplit("}", 1)[-1] == "library_images":
            names += [e.text for e in lib.iter() if isinstance(e.tag, str) and e.tag.count("init_from")]
    return names


class Shapes:
    """Meshcat objects for the geometry objects of one robot, built once each, reading only allowed files."""

    def __init__(self, robot, pin_viz) -> None:
        self.files = RobotFiles.of(robot)
        self.pin_viz = pin_viz  # a pinocchio MeshcatVisualizer: its loadPrimitive
        self.pmv = pinocchio_meshcat()
        self._plain: dict[int, object] = {}

    def refused(self, obj: pin.GeometryObject) -> bool:
        """Whether the geometry's mesh file lies outside the robot's tree (then nothing of it is drawn)."""
        return self.files.mesh(obj.meshPath).refused

    def _primitive(self, obj: pin.GeometryObject):
        import meshcat.geometry as mg

        with warnings.catch_warnings():  # ppgeneric warns itself, naming the geometry
            warnings.simplefilter("ignore")
            shape = self.pin_viz.loadPrimitive(obj)
        return shape if isinstance(shape, mg.Geometry) else None

    @staticmethod
    def _file_geometry(path: Path, scale: np.ndarray):
        """Return a mesh file's geometry without its materials (STL, OBJ or Collada, as Pinocchio's loadMeshFromFile)."""
        import meshcat.geometry as mg

        reader = {".stl": mg.StlMeshGeometry, ".obj": mg.ObjMeshGeometry, ".dae": mg.DaeMeshGeometry}
        return _scaled(reader[path.suffix.lower()].from_file(str(path)), scale)

    def plain(self, obj: pin.GeometryObject, index: int):
        """Geometry without its own materials (for the ghost and the red copy), or ``None``."""
        import coal

        if index not in self._plain:
            g, mesh = obj.geometry, self.files.mesh(obj.meshPath)
            shape = None
            if mesh.refused:
                pass
            elif isinstance(g, coal.ShapeBase):
                shape = self._primitive(obj)
            elif isinstance(g, coal.BVHModelBase) and g.num_tris > 0:
                shape = self.pmv.loadMesh(g)  # vertices already scaled by Pinocchio
            elif mesh.path is not None:
                shape = self._file_geometry(mesh.path, obj.meshScale)
            self._plain[index] = shape
        return self._plain[index]

    def _collada(self, path: Path):
        """Pinocchio's ``DaeMeshGeometry`` of a Collada file, reading only the textures the robot may read."""
        try:
            names = _collada_images(path)
            approved = {Path(n) for n in names if self.files.texture(path, n) is not None}
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                return self.pmv.DaeMeshGeometry(str(path), cache=_OnlyApproved(approved))
        except (OSError, ValueError, TypeError, SyntaxError, UserWarning) as e:
            warnings.warn(f"Collada file {path} not read with its materials ({e}); drawn in one colour",
                          RefusedFileWarning if isinstance(e, UserWarning) else UserWarning, stacklevel=3)
            return None

    def set_normal(self, node, obj: pin.GeometryObject, index: int) -> bool:
        """Draw the geometry with its URDF colour (or a Collada file's own materials) at ``node``."""
        import coal
        import meshcat.geometry as mg

        mesh = self.files.mesh(obj.meshPath)
        if mesh.refused:
            return False
        if mesh.path is not None and mesh.path.suffix.lower() == ".dae" and not obj.overrideMaterial:
            dae = self._collada(mesh.path)
            if dae is not None:
                dae.set_scale(np.asarray(obj.meshScale, dtype=float))
                dae.path = node.path
                node.window.send(dae)
                return True
            geom = self.plain(obj, index)
        else:  # one colour: Pinocchio's triangles of the file (or primitive), else the file itself
            geom = self.plain(obj, index)
            if geom is None and mesh.path is not None and not isinstance(obj.geometry, coal.ShapeBase):
                geom = self._file_geometry(mesh.path, obj.meshScale)
        if geom is None:
            return False
        node.set_object(mg.Mesh(geom, material(np.asarray(obj.meshColor, dtype=float))))
        return True

    def set_plain(self, node, obj: pin.GeometryObject, index: int, rgb: Sequence[float], opacity: float) -> bool:
        """Draw the geometry in one colour ``rgb`` at ``opacity`` (the ghost, the red copy)."""
        import meshcat.geometry as mg

        geom = self.plain(obj, index)
        if geom is None:
            return False
        node.set_object(mg.Mesh(geom, material(rgb, opacity, ghost=opacity < 1.0)))
        return True


__all__ = ["Shapes", "hex_color", "material", "pinocchio_meshcat"]
