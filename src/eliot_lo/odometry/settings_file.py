"""A method's settings file for ``eliot odometry --config FILE``: its settings, or a run's.

FILE is either the settings of one method (a mapping of its config fields, optionally with
``method: NAME``, which must then name the method run) or the ``config.yaml`` of a results
folder (its ``method:`` section records the settings of the run: the method's name, its
config fields and values derived from them, such as ``device_resolved``). A run's
``config.yaml`` replays that run: its method (unless ``--method`` names another, an error)
with its recorded settings, the derived values left out.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from eliot_lo.errors import EliotError

__all__ = ["read_method_settings"]

#: the sections of a results folder's ``config.yaml`` besides ``method``
_RUN_SECTIONS = ("dataset", "pipeline")


def read_method_settings(path: str | Path, method: str | None) -> tuple[str, dict[str, Any]]:
    """``(method, settings)`` from the settings file ``path`` for ``--method`` ``method``
    (``None``: the file's own, else ``gicp``); see the module docs."""
    from eliot_lo.odometry.registry import METHOD_TABLE, load_method_options, method_name

    options = load_method_options(path)
    recorded = options.get("method")
    run = isinstance(recorded, dict) and all(isinstance(options.get(k), dict) for k in _RUN_SECTIONS)
    if run:
        options = dict(recorded)
        recorded = options.get("method")
    elif isinstance(recorded, dict):
        raise EliotError("'method' must name a method; settings go at the top level (or replay a "
                         "results folder's config.yaml)", path=path)
    own = None
    if recorded is not None:
        try:
            own = method_name(str(recorded))
        except EliotError as exc:
            raise EliotError(exc.reason, path=path) from None
    key = method_name(method) if method is not None else own or "gicp"
    if own is not None and own != key:
        raise EliotError(f"the settings of method {own}, not {key}: pass --method {own}", path=path)
    options.pop("method", None)
    if run:  # values the run derived and recorded (device_resolved, the weights' model, ...)
        fields = METHOD_TABLE[key].config.model_fields
        options = {k: v for k, v in options.items() if k in fields}
    return key, options
