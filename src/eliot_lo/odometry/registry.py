"""The method table: every odometry method by name, and :func:`make_estimator`.

====================  ====================================================================
method                what it is (options: the fields of its config class)
====================  ====================================================================
``eliot``             ELiOT network, frame to frame (:class:`~eliot_lo.odometry.learned.EliotConfig`; ``weights=`` required)
``icp_pt2pt``         ICP point-to-point, frame to frame (:class:`~eliot_lo.odometry.classic.ClassicConfig`)
``icp_pt2pl``         ICP point-to-plane, frame to frame (:class:`~eliot_lo.odometry.classic.ClassicConfig`)
``gicp``              GICP, frame to frame (:class:`~eliot_lo.odometry.classic.ClassicConfig`)
``kiss_icp``          KISS-ICP (:class:`~eliot_lo.odometry.classic.KissICPConfig`)
``eliot_gicp``        ELiOT's motion as the initial guess of GICP (:class:`~eliot_lo.odometry.learned.EliotGicpConfig`)
``eliot_kiss``        ELiOT's motion as the prediction of KISS-ICP (:class:`~eliot_lo.odometry.kiss_prior.EliotKissConfig`)
====================  ====================================================================

:data:`METHOD_TABLE` (``{name: Method(config class, factory, learned)}``, as 3DETR's
``MODEL_FUNCS``) is the one place that knows the methods: the names, their settings, how
each is built and which need ELiOT weights. :func:`method_name` is the one spelling rule
(``GICP``, ``eliot-gicp`` and `` Eliot_GICP `` name methods too) and :func:`with_weights`
the one "a learned method needs weights" rule, for the library and every command.

Unknown methods and unknown or invalid options raise :class:`~eliot_lo.errors.EliotError`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

from pydantic import BaseModel, ValidationError

from eliot_lo.errors import EliotError
from eliot_lo.odometry.base import Estimator
from eliot_lo.odometry.classic import ClassicConfig, FrameToFrameICP, KissICPConfig, KissICPEstimator
from eliot_lo.odometry.kiss_prior import EliotKissConfig, EliotKissEstimator
from eliot_lo.odometry.learned import EliotConfig, EliotEstimator, EliotGicpConfig, EliotGicpEstimator

__all__ = [
    "LEARNED_METHODS",
    "METHODS",
    "METHOD_TABLE",
    "Method",
    "load_method_options",
    "make_estimator",
    "method_name",
    "options_by_method",
    "with_weights",
]


class Method(NamedTuple):
    """One row of :data:`METHOD_TABLE`."""

    config: type[BaseModel]  # the method's settings (the options of make_estimator)
    factory: Callable[[Any], Estimator]  # validated settings -> estimator
    learned: bool  # needs ELiOT weights (weights=)


def _frame_to_frame(name: str, registration: str) -> Callable[[ClassicConfig], Estimator]:
    """Factory of the frame-to-frame method ``name``: small_gicp's ``registration``."""

    def build(cfg: ClassicConfig) -> Estimator:
        if "registration" in cfg.model_fields_set and cfg.registration != registration:
            raise EliotError(f"method {name} is registration {registration}, not {cfg.registration}")
        return FrameToFrameICP(cfg.model_copy(update={"registration": registration}), name=name)

    return build


#: name -> (config class, factory, learned)
METHOD_TABLE: dict[str, Method] = {
    "eliot": Method(EliotConfig, EliotEstimator, True),
    "icp_pt2pt": Method(ClassicConfig, _frame_to_frame("icp_pt2pt", "ICP"), False),
    "icp_pt2pl": Method(ClassicConfig, _frame_to_frame("icp_pt2pl", "PLANE_ICP"), False),
    "gicp": Method(ClassicConfig, _frame_to_frame("gicp", "GICP"), False),
    "kiss_icp": Method(KissICPConfig, KissICPEstimator, False),
    "eliot_gicp": Method(EliotGicpConfig, EliotGicpEstimator, True),
    "eliot_kiss": Method(EliotKissConfig, EliotKissEstimator, True),
}
METHODS = tuple(METHOD_TABLE)
#: methods that need ``weights=``
LEARNED_METHODS = tuple(name for name, m in METHOD_TABLE.items() if m.learned)


def method_name(method: str) -> str:
    """The table's name of ``method`` (``" GICP"``, ``"eliot-gicp"`` -> ``"gicp"``,
    ``"eliot_gicp"``); :class:`EliotError` for a method not in the table."""
    key = str(method).strip().lower().replace("-", "_")
    if key not in METHOD_TABLE:
        raise EliotError(f"unknown odometry method {method!r}; choose from {', '.join(METHODS)}")
    return key


def options_by_method(options: Mapping[str, Mapping[str, Any]], path: Any = None) -> dict[str, dict[str, Any]]:
    """``{method: settings}`` keyed by the table's names (:func:`method_name`: ``ELIOT:`` and
    ``eliot-gicp:`` settings reach ``eliot`` and ``eliot_gicp``). :class:`EliotError` (naming
    ``path``, the file they came from) for a value that is not a mapping, an unknown method,
    or one method given twice."""
    out: dict[str, dict[str, Any]] = {}
    for key, value in options.items():
        if not isinstance(value, Mapping):
            raise EliotError(f"settings of method {key!r} must be a mapping", path=path)
        try:
            name = method_name(key)
        except EliotError as exc:
            raise EliotError(exc.reason, path=path) from None
        if name in out:
            raise EliotError(f"settings of method {name} are given twice", path=path)
        out[name] = dict(value)
    return out


def _validate(cls: type[BaseModel], method: str, options: Mapping[str, Any]) -> BaseModel:
    try:
        return cls(**options)
    except ValidationError as exc:
        msgs = "; ".join(f"{'.'.join(str(p) for p in e['loc']) or 'options'}: {e['msg']}" for e in exc.errors())
        raise EliotError(f"method {method}: {msgs}") from None


def make_estimator(method: str, **options: Any) -> Estimator:
    """Build the estimator ``method`` (see the module table) with its settings ``options``."""
    name = method_name(method)
    row = METHOD_TABLE[name]
    return row.factory(_validate(row.config, name, options))


def with_weights(method: str, options: Mapping[str, Any], weights: Any = None) -> dict[str, Any]:
    """``options`` of ``method`` (a table name), with ``weights`` filled in for a learned method
    unless the options name their own: ``weights`` when given, else the weights shipped with
    the package; :class:`EliotError` when neither exists. Other methods: unchanged."""
    out = dict(options)
    if not METHOD_TABLE[method].learned or "weights" in out:
        return out
    if weights is None:
        from eliot_lo.odometry.learned import shipped_weights

        weights = shipped_weights()
        if weights is None:
            raise EliotError(f"method {method} needs --weights (no default weights shipped with this install)")
    out["weights"] = weights
    return out


def load_method_options(path) -> dict[str, Any]:
    """Read a YAML / JSON file of method settings (a mapping) -> ``dict``; it may start from
    another file with ``extends: PATH`` (:func:`eliot_lo.io.config.load_tree`).

    For ``eliot odometry`` the mapping holds the settings of the chosen method; for
    ``eliot benchmark`` it maps method names to their settings.
    """
    from pathlib import Path

    from eliot_lo.io.config import load_tree

    path = Path(path)
    if not path.is_file():
        raise EliotError("config file not found", path=path)
    return load_tree(path, "method config")
