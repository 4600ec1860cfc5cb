"""The one config-file loader: YAML / JSON -> ``dict``, presets by name, ``extends:``.

Every config kind (model: :func:`eliot_lo.model.config.load_model_config`, training:
:func:`eliot_lo.train.config.load_experiment_config`, method settings:
:func:`eliot_lo.odometry.registry.load_method_options`) reads its files here:

* :func:`read_mapping`: one file (JSON is YAML) -> ``dict`` (empty file: ``{}``);
  :class:`~eliot_lo.errors.EliotError` naming the file, and the 1-based line for a YAML
  syntax error, for unreadable files and files that are not a mapping.
* :func:`preset_names` / :func:`locate`: every ``*.yaml`` in a kind's presets folder is a
  preset named by its stem; a name that is no preset is a path.
* :func:`load_tree`: a file whose ``extends: NAME_OR_PATH`` (a preset, or a path relative
  to the extending file) is loaded first and deep-merged under it (:func:`deep_merge`:
  the child's keys win, mappings merge key by key, lists are replaced), recursively; a
  cycle or a missing parent is an :class:`EliotError` naming the extending file.

Derived values (what a kind computes from its settings) are the kind's own business and
live with its pydantic classes, not here.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path

import yaml

from eliot_lo.errors import EliotError

__all__ = ["deep_merge", "load_tree", "locate", "preset_names", "read_mapping"]


def preset_names(presets: Path | None) -> tuple[str, ...]:
    """The presets of a folder: the stems of its ``*.yaml`` files, sorted (none for ``None``)."""
    return () if presets is None else tuple(sorted(f.stem for f in presets.glob("*.yaml")))


def locate(name_or_path: str | Path, presets: Path | None = None) -> Path:
    """The file of preset ``name_or_path`` in ``presets``, else ``name_or_path`` as a path
    (``~`` expanded); whether it exists is the caller's check (each kind says it its way)."""
    name = str(name_or_path)
    if name in preset_names(presets):
        return presets / f"{name}.yaml"
    return Path(name).expanduser()


def read_mapping(path: Path, what: str) -> dict:
    """The mapping in the YAML (or JSON) file ``path``; ``what`` names the kind in messages
    (``"model config"``)."""
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.MarkedYAMLError as exc:
        line = exc.problem_mark.line + 1 if exc.problem_mark is not None else None
        raise EliotError(f"invalid YAML: {exc.problem}", path=path, line=line) from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        reason = getattr(exc, "strerror", None) or exc
        raise EliotError(f"cannot read {what}: {reason}", path=path) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise EliotError(f"a {what} must be a mapping of settings", path=path)
    return data


def deep_merge(base: dict, update: dict, *, restart: str | None = None) -> dict:
    """``base`` updated by ``update`` (neither is changed): mappings merge key by key at every
    depth, anything else in ``update`` replaces. A mapping of ``update`` holding the key
    ``restart`` (e.g. ``preset``: it names its own base) replaces instead of merging."""
    out = copy.deepcopy(base)
    for key, value in update.items():
        old = out.get(key)
        if isinstance(value, dict) and isinstance(old, dict) and (restart is None or restart not in value):
            out[key] = deep_merge(old, value, restart=restart)
        else:
            out[key] = copy.deepcopy(value)
    return out


def load_tree(
    path: Path,
    what: str,
    presets: Path | None = None,
    merge: Callable[[dict, dict], dict] = deep_merge,
    _seen: tuple[Path, ...] = (),
) -> dict:
    """The settings of the existing file ``path`` with its ``extends:`` chain resolved
    (``merge(parent, child)``, :func:`deep_merge` by default); ``extends`` itself is removed.
    Messages name ``path`` as given and the parents' files resolved."""
    if path.resolve() in _seen:
        raise EliotError(f"circular 'extends' in {what}s", path=path)
    raw = read_mapping(path, what)
    parent = raw.pop("extends", None)
    if parent is None:
        return raw
    names = preset_names(presets)
    parent_path = locate(parent, presets) if str(parent) in names else Path(str(parent))
    if not parent_path.is_absolute():
        parent_path = path.parent / parent_path
    if not parent_path.is_file():  # the mistake is in this file
        listed = f"; presets: {', '.join(names)}" if names else ""
        raise EliotError(f"extends: {str(parent)!r}: {what} not found ({parent_path}{listed})", path=path)
    return merge(load_tree(parent_path.resolve(), what, presets, merge, _seen + (path.resolve(),)), raw)
