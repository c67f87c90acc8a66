"""Silence C-level stdout while PyBullet loads URDFs (``URDF_MERGE_FIXED_LINKS`` prints a
line per merged link from C code, which would flood logs with one block per env). The
helper lives in :mod:`bullet_envs.quiet`; this module keeps the old import path."""
from bullet_envs.quiet import quiet_stdout

__all__ = ["quiet_stdout"]
