"""URDF assets shipped with bullet_envs (installed as the package ``bullet_envs.assets``).

Code should look assets up through ``bullet_envs.sim.asset_path``, which also works when a
source checkout shadows a non-editable install (then ``bullet_envs.assets`` does not exist
in the checkout's ``bullet_envs/`` and this folder is found beside it)."""
from pathlib import Path

ASSET_DIR = Path(__file__).resolve().parent


def asset_path(relative: str) -> str:
    """Absolute path of an asset file, e.g. ``asset_path("fetch/fetch.urdf")``.

    Raises FileNotFoundError naming the missing file and the asset directory.
    """
    path = ASSET_DIR / relative
    if not path.is_file():
        raise FileNotFoundError(f"asset {relative!r} not found in {ASSET_DIR}")
    return str(path)
