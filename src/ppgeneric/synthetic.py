"""Synthetic arms for tests and benchmarks: a serial chain of n revolute joints as a URDF."""

from __future__ import annotations

from pathlib import Path


def chain_urdf(n: int, length: float = 0.3, mass: float = 1.0) -> str:
    """URDF text of an n-joint serial chain: alternating y/z axes, links along x, 100 N m limits."""
    if n < 1:
        raise ValueError(f"a chain needs n >= 1 joints, got {n}")
    parts = ['<?xml version="1.0"?>', f'<robot name="chain{n}">', '  <link name="base"/>']
    parent = "base"
    for i in range(n):
        axis = "0 1 0" if i % 2 == 0 else "0 0 1"
        m = mass * (0.9 ** i)
        ixx, iyy = 0.001 * m, m * length**2 / 12
        origin = "0 0 0" if i == 0 else f"{length} 0 0"
        parts += [
            f'  <joint name="j{i + 1}" type="revolute">',
            f'    <parent link="{parent}"/><child link="l{i + 1}"/>',
            f'    <origin xyz="{origin}" rpy="0 0 0"/><axis xyz="{axis}"/>',
            '    <limit lower="-3.0" upper="3.0" effort="100" velocity="5"/>',
            "  </joint>",
            f'  <link name="l{i + 1}">',
            f'    <inertial><origin xyz="{length / 2} 0 0"/><mass value="{m:.6g}"/>',
            f'      <inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{iyy:.6g}"/></inertial>',
            f'    <visual><origin xyz="{length / 2} 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.03" length="{length}"/></geometry></visual>',
            "  </link>",
        ]
        parent = f"l{i + 1}"
    parts.append("</robot>")
    return "\n".join(parts) + "\n"


def write_chain_urdf(path: str | Path, n: int, **kw) -> Path:
    path = Path(path)
    path.write_text(chain_urdf(n, **kw))
    return path


# --------------------------------------------------------------------------- seeded random chains

#: Standard gravity the effort limits of a random chain are sized against [m/s^2].
_G = 9.81


def random_chain(
    n_links: int,
    seed: int,
    length: tuple[float, float] = (0.15, 0.4),
    radius: tuple[float, float] = (0.03, 0.06),
    density: float = 1500.0,
    effort_margin: float = 3.0,
    accel_margin: float = 20.0,
    velocity: tuple[float, float] = (2.0, 4.0),
    name: str | None = None,
) -> str:
    """URDF text of a seeded random serial chain of ``n_links`` revolute joints.

    Joint 1 turns about the vertical ``z``; the others alternate between a
    pitch axis ``y`` and a roll axis ``x`` along the link, so gravity loads
    every pitch joint and the chain bends in 3-D. Link ``i`` is a solid
    cylinder along its ``x`` axis (length and radius drawn uniformly from
    ``length`` and ``radius`` [m]) of density ``density`` [kg/m^3] (a light
    aluminium tube with its motor, ~1500 kg/m^3 averaged over the cylinder),
    so masses and inertias come from one shape and are physically valid by
    construction (``I1 + I2 >= I3``). Joint ranges are drawn in
    ``[±2, ±3]`` rad, velocity limits in ``velocity`` [rad/s].

    Effort limits are generous against gravity: joint ``i`` gets
    ``effort_margin`` times the worst static gravity torque it can see (every
    link it carries stretched horizontally), plus ``accel_margin`` [rad/s^2]
    times the largest inertia it can see (the outboard links stretched),
    rounded up to the next newton-metre.

    The same ``(n_links, seed, ...)`` gives the same text.
    """
    import numpy as np

    if n_links < 1:
        raise ValueError(f"a chain needs n_links >= 1 joints, got {n_links}")
    rng = np.random.default_rng(seed)
    L = rng.uniform(*length, size=n_links)
    r = rng.uniform(*radius, size=n_links)
    r = np.minimum(r, 0.45 * L)
    m = density * np.pi * r**2 * L
    ixx = 0.5 * m * r**2  # about the link's own axis
    iyy = m * (3 * r**2 + L**2) / 12.0
    lim = rng.uniform(2.0, 3.0, size=n_links)
    vel = rng.uniform(*velocity, size=n_links)
    axes = ["0 0 1"] + ["0 1 0" if i % 2 == 1 else "1 0 0" for i in range(1, n_links)]
    # worst static gravity torque and inertia seen by joint i: links i.. stretched out along x
    effort = np.empty(n_links)
    for i in range(n_links):
        arm = np.cumsum(L[i:]) - L[i:] / 2.0  # distance of each outboard centre of mass from joint i
        grav = float(np.sum(m[i:] * _G * arm))
        inert = float(np.sum(iyy[i:] + m[i:] * arm**2))
        effort[i] = np.ceil(effort_margin * grav + accel_margin * inert)
    title = name or f"random_chain{n_links}_s{seed}"
    parts = ['<?xml version="1.0"?>', f'<robot name="{title}">', '  <link name="base"/>']
    parent = "base"
    for i in range(n_links):
        origin = "0 0 0.1" if i == 0 else f"{L[i - 1]:.6g} 0 0"
        parts += [
            f'  <joint name="j{i + 1}" type="revolute">',
            f'    <parent link="{parent}"/><child link="l{i + 1}"/>',
            f'    <origin xyz="{origin}" rpy="0 0 0"/><axis xyz="{axes[i]}"/>',
            f'    <limit lower="{-lim[i]:.6g}" upper="{lim[i]:.6g}" effort="{effort[i]:.6g}" velocity="{vel[i]:.6g}"/>',
            "  </joint>",
            f'  <link name="l{i + 1}">',
            f'    <inertial><origin xyz="{L[i] / 2:.6g} 0 0"/><mass value="{m[i]:.6g}"/>',
            f'      <inertia ixx="{ixx[i]:.6g}" ixy="0" ixz="0" iyy="{iyy[i]:.6g}" iyz="0" izz="{iyy[i]:.6g}"/></inertial>',
            f'    <visual><origin xyz="{L[i] / 2:.6g} 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="{r[i]:.6g}" length="{L[i]:.6g}"/></geometry></visual>',
            "  </link>",
        ]
        parent = f"l{i + 1}"
    parts.append("</robot>")
    return "\n".join(parts) + "\n"


def write_random_chain(path: str | Path, n_links: int, seed: int, **kw) -> Path:
    """Write :func:`random_chain` to ``path`` (atomically) and return the path."""
    import os

    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(random_chain(n_links, seed, **kw))
    os.replace(tmp, path)
    return path
