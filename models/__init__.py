"""MJCF models of the simulated systems (installed as the package ``fpilco_models``)."""

from importlib import resources
from pathlib import Path


def model_path(name: str = "cartpole.xml") -> Path:
    """Filesystem path of a shipped MJCF file."""
    path = Path(str(resources.files(__name__) / name))
    if not path.is_file():
        raise FileNotFoundError(f"MJCF model {name!r} is not shipped with fpilco_models ({path})")
    return path
