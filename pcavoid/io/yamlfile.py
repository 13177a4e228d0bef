"""Reading the project's YAML files (grids, layouts): one place for the file and syntax errors."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pcavoid.errors import ConfigError


def read_yaml(path: Path) -> Any:
    """The parsed document; :class:`ConfigError` naming the file when it cannot be read or parsed."""
    import yaml

    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise ConfigError(f"{path}: {err.strerror}") from err
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML ({str(err).splitlines()[0]})") from err
