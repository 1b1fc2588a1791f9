"""ppgeneric: robust, learning and fault-tolerant arm controllers on any URDF arm."""

__version__ = "0.1.0"
