"""Files a robot may read: its meshes and textures, and only inside its own package or folder tree.

A robot package from someone else must not carry files of the machine into a
shared ``animation.html`` (a Collada ``<init_from>`` naming ``/etc/passwd``,
``../..`` or a key, a ``package://NAME/../..`` mesh, a symlink pointing out).
So every file the visualisation reads is checked first, on its *real* path
(symlinks resolved), against the robot's tree:

- the folder of its URDF, or the ROS package holding it (the nearest folder
  above the URDF with a ``package.xml``);
- each package the URDF names as ``package://NAME/`` (``NAME`` itself never
  ``.`` or ``..``), found in the robot's ``package_dirs`` or in
  ``ROS_PACKAGE_PATH`` / ``AMENT_PREFIX_PATH`` as Pinocchio finds it.

A URDF mesh (the geometry's ``meshPath``, resolved by Pinocchio) outside the
tree is refused: the geometry is not drawn at all (not even the triangles
Pinocchio read from it; Pinocchio parses every mesh a URDF names when
:mod:`ppgeneric.model` loads the robot, and this keeps them out of the page). A Collada texture is refused when its name is an
absolute path or a URI, when its real path leaves the tree (``..`` inside
the tree is fine), when it is not an image (:data:`IMAGE_SUFFIXES`) or not
found. A refused file is named in a :class:`RefusedFileWarning` and never
read. Note that a URDF kept directly in a folder such as your home folder
makes that whole folder its tree: keep robots in their own folders.
"""

from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

#: Suffixes of the mesh files meshcat reads (others are drawn from Pinocchio's triangles).
MESH_SUFFIXES = (".dae", ".stl", ".obj")
#: Suffixes a texture must have (on its name and on its real path).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tga", ".gif", ".tif", ".tiff", ".webp")
_URI = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")


class RefusedFileWarning(UserWarning):
    """A file named by a robot (mesh or texture) was refused and not read."""


class MeshFile(NamedTuple):
    """What a geometry's ``meshPath`` allows: ``path`` (real) to read, or ``refused`` (draw nothing)."""

    path: Path | None
    refused: bool


def _package_names(urdf_xml: str) -> list[str]:
    names = set(re.findall(r"package://([^/\"'<>\s]+)/", urdf_xml or ""))
    return sorted(n for n in names if n not in (".", "..") and "\\" not in n)


def _env_package_dirs() -> list[Path]:
    dirs = [Path(p) for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]
    dirs += [Path(p) / "share" for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return dirs


def _package_root(urdf_path: Path) -> Path:
    """Return the ROS package above the URDF (nearest folder with a ``package.xml``), else the URDF's folder."""
    folder = urdf_path.parent
    for parent in (folder, *folder.parents):
        if (parent / "package.xml").is_file():
            return parent
    return folder


@dataclass
class RobotFiles:
    """The real folders a robot's meshes and textures may come from; decisions are warned once each.

    Build it with :meth:`of`. ``roots`` are real paths (symlinks resolved).
    """

    roots: tuple[Path, ...]
    _meshes: dict[str, MeshFile] = field(default_factory=dict, repr=False)
    _warned: set[str] = field(default_factory=set, repr=False)

    @classmethod
    def of(cls, robot) -> "RobotFiles":
        """Return the tree of a :class:`~ppgeneric.model.Robot`: its URDF's folder or package, and its ``package://`` packages."""
        roots: list[Path] = []
        if getattr(robot, "urdf_path", None):
            roots.append(_package_root(Path(robot.urdf_path).resolve()))
        dirs = [Path(d) for d in getattr(robot, "package_dirs", [])] + _env_package_dirs()
        for name in _package_names(getattr(robot, "urdf_xml", "")):
            for d in dirs:
                if (d / name).is_dir():
                    roots.append((d / name).resolve())
        return cls(tuple(dict.fromkeys(roots)))

    def inside(self, path: str | os.PathLike) -> bool:
        """Whether ``path``'s real path (symlinks resolved) lies in one of the roots."""
        real = Path(os.path.realpath(path))
        return any(real == root or root in real.parents for root in self.roots)

    def _refuse(self, what: str, name: str, reason: str, outcome: str = "not read") -> None:
        key = f"{what}\0{name}\0{reason}"
        if key not in self._warned:
            self._warned.add(key)
            warnings.warn(f"{what} {name!r} refused ({reason}); {outcome}", RefusedFileWarning, stacklevel=4)

    def _outside(self) -> str:
        return "outside the robot's folder tree: " + ", ".join(str(r) for r in self.roots)

    def mesh(self, mesh_path: str) -> MeshFile:
        """Check a geometry's ``meshPath``: a file outside the tree is refused, anything else allowed.

        ``path`` is the real path of a mesh file meshcat can read
        (:data:`MESH_SUFFIXES`), or ``None`` (a primitive, a missing file, or
        a format drawn from Pinocchio's triangles).
        """
        if mesh_path not in self._meshes:
            # a primitive's meshPath is a bare word ("BOX"), not a file, even if the current folder has one
            names_file = bool(mesh_path) and (os.sep in mesh_path or bool(Path(mesh_path).suffix))
            if not names_file or not os.path.exists(mesh_path):
                found = MeshFile(None, False)
            elif not self.inside(mesh_path):
                self._refuse("mesh", mesh_path, self._outside(), "not drawn, nothing of it in the page")
                found = MeshFile(None, True)
            else:
                real = Path(os.path.realpath(mesh_path))
                ok = real.is_file() and Path(mesh_path).suffix.lower() in MESH_SUFFIXES
                found = MeshFile(real if ok else None, False)
            self._meshes[mesh_path] = found
        return self._meshes[mesh_path]

    def texture(self, collada: Path, name: str | None) -> Path | None:
        """Return the real path of a Collada file's texture ``name`` if it may be read, else ``None`` (warned)."""
        what = f"texture of {collada}:"
        if name is None or not name.strip():
            self._refuse(what, str(name), "an empty name")
            return None
        if Path(name).is_absolute() or name.startswith("\\"):
            self._refuse(what, name, "an absolute path")
            return None
        if _URI.match(name):  # file://, http://, C:/ ...
            self._refuse(what, name, "a URI or drive, not a file of the robot")
            return None
        candidate = collada.parent / name
        if not self.inside(candidate):
            self._refuse(what, name, self._outside())
            return None
        real = Path(os.path.realpath(candidate))
        for suffix in dict.fromkeys((Path(name).suffix.lower(), real.suffix.lower())):
            if suffix not in IMAGE_SUFFIXES:
                self._refuse(what, name, f"not an image: suffix {suffix or '(none)'!r}, allowed {' '.join(IMAGE_SUFFIXES)}")
                return None
        if not real.is_file():
            self._refuse(what, name, "not found")
            return None
        return real


__all__ = ["IMAGE_SUFFIXES", "MESH_SUFFIXES", "MeshFile", "RefusedFileWarning", "RobotFiles"]
