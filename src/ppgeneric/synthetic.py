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
