"""The method table: every odometry method by name, its settings, and how it is built.

====================  ====================================================================
method                what it is (options: the fields of its config class)
====================  ====================================================================
``eliot``             ELiOT network, frame to frame (:class:`~eliot_lo.odometry.learned.EliotConfig`; ``weights=`` required)
``icp_pt2pt``         ICP point-to-point, frame to frame (:class:`~eliot_lo.odometry.classic.ClassicConfig`)
``icp_pt2pl``         ICP point-to-plane, frame to frame (:class:`~eliot_lo.odometry.classic.ClassicConfig`)
``gicp``              GICP, frame to frame (:class:`~eliot_lo.odometry.classic.ClassicConfig`)
``kiss_icp``          KISS-ICP (:class:`~eliot_lo.odometry.classic.KissICPConfig`)
``eliot_gicp``        ELiOT's motion as the initial guess of GICP (:class:`~eliot_lo.odometry.learned.EliotGicpConfig`)
``eliot_kiss``        ELiOT's motion as the prediction of KISS-ICP, refined by GICP (:class:`~eliot_lo.odometry.kiss_prior.EliotKissConfig`)
====================  ====================================================================

:data:`METHOD_TABLE` (``{name: Method(config class, factory, learned, thread fields)}``, as
3DETR's ``MODEL_FUNCS``) is the one place that knows the methods: the names, their
settings, how each is built, which need ELiOT weights and which settings hold its CPU
threads. :func:`method_name` is the one spelling rule (``GICP``, ``eliot-gicp`` and
`` Eliot_GICP `` name methods too).

Run settings. :func:`resolve` turns what a command (or a script) gives into the validated
settings of one method, by one rule for every entry point (``eliot odometry``,
``benchmark``, ``demo``, :func:`~eliot_lo.odometry.benchmark.run_benchmark`):

1. the settings file (:func:`load_method_options`): the method's own settings, or a results
   folder's ``config.yaml``, which replays that run's method and settings;
2. the :class:`RunFlags` a command line gives, each one only when given, over the file:
   ``weights`` and ``device`` (learned methods only; another method refuses them),
   ``batch_size`` (methods with a batched mode; others have no such setting and ignore
   it), ``threads`` (every thread setting of the method, :attr:`Method.threads`; the rule of
   :func:`eliot_lo.threads.resolve`: without the flag the file's count, else
   :data:`~eliot_lo.threads.ODOMETRY_THREADS`), ``deskew`` (every method's ``deskew``
   setting, :mod:`eliot_lo.odometry.deskew`);
3. a learned method with no weights gets the package's own
   (:func:`~eliot_lo.odometry.learned.shipped_weights`);
4. the result is validated by the method's config class.

The other :class:`RunFlags` are not method settings: ``map`` (``--save-map``: a
:class:`~eliot_lo.mapping.MapSettings`, the run's ``map.ply``), ``rerun`` and
``visualize`` (a :class:`~eliot_lo.odometry.recording.Recording` of the run). :func:`resolve`
leaves them; the command hands them to the pipeline, and
:func:`~eliot_lo.odometry.benchmark.run_benchmark` to each of its runs.

:func:`resolve_many` does the same for several methods from one file mapping method names
to settings. Unknown methods and unknown or invalid options raise
:class:`~eliot_lo.errors.EliotError`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from eliot_lo import threads as cpu_threads
from eliot_lo.errors import EliotError
from eliot_lo.odometry.base import Estimator
from eliot_lo.odometry.classic import ClassicConfig, FrameToFrameICP, KissICPConfig, KissICPEstimator
from eliot_lo.odometry.kiss_prior import EliotKissConfig, EliotKissEstimator
from eliot_lo.odometry import learned
from eliot_lo.odometry.learned import EliotConfig, EliotEstimator, EliotGicpConfig, EliotGicpEstimator
from eliot_lo.mapping import MapSettings
from eliot_lo.odometry.results import read_run_config

__all__ = [
    "LEARNED_METHODS",
    "METHODS",
    "METHOD_TABLE",
    "Method",
    "Resolved",
    "RunFlags",
    "default_settings",
    "load_method_options",
    "make_estimator",
    "method_name",
    "options_by_method",
    "resolve",
    "resolve_many",
]


class Method(NamedTuple):
    """One row of :data:`METHOD_TABLE`."""

    config: type[BaseModel]  # the method's settings (the options of make_estimator)
    factory: Callable[[Any], Estimator]  # validated settings -> estimator
    learned: bool  # needs ELiOT weights (weights=); takes the weights and device flags
    #: the settings that hold its CPU threads (a dotted name reaches a nested section)
    threads: tuple[str, ...] = ("num_threads",)


class _FrameToFrame(NamedTuple):
    """Factory of the frame-to-frame method ``name``: small_gicp's ``registration``."""

    name: str
    registration: str

    def __call__(self, cfg: ClassicConfig) -> Estimator:
        if "registration" in cfg.model_fields_set and cfg.registration != self.registration:
            raise EliotError(f"method {self.name} is registration {self.registration}, not {cfg.registration}")
        return FrameToFrameICP(cfg.model_copy(update={"registration": self.registration}), name=self.name)


def _frame_to_frame(name: str, registration: str) -> Callable[[ClassicConfig], Estimator]:
    return _FrameToFrame(name, registration)


#: name -> (config class, factory, learned)
METHOD_TABLE: dict[str, Method] = {
    "eliot": Method(EliotConfig, EliotEstimator, True),
    "icp_pt2pt": Method(ClassicConfig, _frame_to_frame("icp_pt2pt", "ICP"), False),
    "icp_pt2pl": Method(ClassicConfig, _frame_to_frame("icp_pt2pl", "PLANE_ICP"), False),
    "gicp": Method(ClassicConfig, _frame_to_frame("gicp", "GICP"), False),
    "kiss_icp": Method(KissICPConfig, KissICPEstimator, False, ("max_num_threads",)),
    "eliot_gicp": Method(EliotGicpConfig, EliotGicpEstimator, True, ("num_threads", "gicp.num_threads")),
    "eliot_kiss": Method(
        EliotKissConfig, EliotKissEstimator, True, ("num_threads", "kiss.max_num_threads", "refine.num_threads")
    ),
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


def make_estimator(method: str, config: BaseModel | None = None, **options: Any) -> Estimator:
    """Build the estimator ``method`` (see the module table) from its validated ``config``
    (what :func:`resolve` returns), or from its settings ``options``."""
    name = method_name(method)
    row = METHOD_TABLE[name]
    if config is None:
        config = _validate(row.config, name, options)
    elif options or not isinstance(config, row.config):
        raise EliotError(f"method {name}: give a {row.config.__name__} or options, not both")
    return row.factory(config)


class RunFlags(BaseModel):
    """The run settings of a command line, each ``None`` (``visualize``: ``False``) when not
    given (see the module docs)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    weights: Path | None = Field(None, description="ELiOT weights of the learned methods")
    device: str | None = Field(None, description="device of the learned methods")
    batch_size: int | None = Field(None, description="scans per batch of a method with a batched mode")
    threads: int | None = Field(None, description="CPU threads of the method (eliot_lo.threads.resolve)")
    deskew: bool | None = Field(None, description="the method's deskew setting (eliot_lo.odometry.deskew)")
    map: MapSettings | None = Field(None, description="write the run's map (map.ply) with these settings")
    rerun: Path | None = Field(None, description="write a rerun recording (.rrd) of the run here")
    visualize: bool = Field(False, description="stream the run to a rerun viewer it spawns (where a display exists)")

    def for_learned(self, learned: bool) -> RunFlags:
        """These flags for a method of a comparison: weights and device only for learned ones."""
        return self if learned else self.model_copy(update={"weights": None, "device": None})

    @property
    def recorded(self) -> bool:
        """Whether the run is recorded with rerun (``rerun`` or ``visualize`` given)."""
        return self.rerun is not None or self.visualize

    def recording(self):
        """The :class:`~eliot_lo.odometry.recording.Recording` these flags ask for, opened
        (a context manager: committed when its block succeeds), or ``None``."""
        from eliot_lo.odometry.recording import Recording

        return Recording(self.rerun, visualize=self.visualize) if self.recorded else None


class Resolved(NamedTuple):
    """What :func:`resolve` returns: the method's table name and its validated settings."""

    method: str
    config: BaseModel


def _set(options: dict[str, Any], dotted: str, value: Any, *, override: bool) -> None:
    """``options[a][b] = value`` for ``dotted`` ``"a.b"`` (sections copied), unless set and not ``override``."""
    head, _, rest = dotted.partition(".")
    if rest:
        section = dict(options.get(head) or {})
        _set(section, rest, value, override=override)
        options[head] = section
    elif override or head not in options:
        options[head] = value


def resolve(
    method: str | None, config_file: str | Path | Mapping[str, Any] | None = None, flags: RunFlags | None = None
) -> Resolved:
    """The validated settings of ``method`` from its settings file (a path, or its content as
    a mapping; a results folder's ``config.yaml`` replays that run) and the command line's
    ``flags``, by the rule of the module docs. ``method=None``: the replayed run's method,
    else ``gicp``."""
    flags = flags or RunFlags()
    options = dict(config_file) if isinstance(config_file, Mapping) else (
        load_method_options(config_file) if config_file is not None else {}
    )
    run = read_run_config(options, path=None if isinstance(config_file, Mapping) else config_file)
    if run is not None:
        if method is not None and method_name(method) != method_name(run.method):
            raise EliotError(f"the config file is a run of method {run.method}, not {method_name(method)}", path=config_file)
        method = run.method
        fields = METHOD_TABLE[method_name(method)].config.model_fields
        options = {k: v for k, v in run.settings.items() if k in fields}  # not what the run derived
    name = method_name(method or "gicp")
    row = METHOD_TABLE[name]
    if not row.learned and (flags.weights is not None or flags.device is not None):
        raise EliotError(f"--weights / --device are for the learned methods ({', '.join(LEARNED_METHODS)}), not {name}")
    for key in ("weights", "device"):
        if getattr(flags, key) is not None:
            options[key] = getattr(flags, key)
    if flags.batch_size is not None and "batch_size" in row.config.model_fields:
        options["batch_size"] = flags.batch_size
    if flags.deskew is not None:
        options["deskew"] = flags.deskew
    n = cpu_threads.resolve(flags.threads, cpu_threads.ODOMETRY_THREADS)
    for dotted in row.threads:
        _set(options, dotted, n, override=flags.threads is not None)
    if row.learned and "weights" not in options:
        options["weights"] = learned.shipped_weights()
        if options["weights"] is None:
            raise EliotError(f"method {name} needs --weights (no default weights shipped with this install)")
    return Resolved(name, _validate(row.config, name, options))


def resolve_many(
    methods: Sequence[str], config_file: str | Path | Mapping[str, Any] | None = None, flags: RunFlags | None = None
) -> dict[str, BaseModel]:
    """``{method: validated settings}`` of ``methods`` (table names, each once) from one
    settings file mapping method names to their settings (a path, or its content), and the
    ``flags`` (weights and device reach the learned methods only); see :func:`resolve`."""
    flags = flags or RunFlags()
    path = None if isinstance(config_file, Mapping) else config_file
    given = config_file if isinstance(config_file, Mapping) else (
        load_method_options(config_file) if config_file is not None else {}
    )
    by_method = options_by_method(given, path=path)
    out: dict[str, BaseModel] = {}
    for m in methods:
        name = method_name(m)
        out[name] = resolve(name, by_method.get(name, {}), flags.for_learned(METHOD_TABLE[name].learned)).config
    return out


def load_method_options(path) -> dict[str, Any]:
    """Read a YAML / JSON file of method settings (a mapping) -> ``dict``; it may start from
    another file with ``extends: PATH`` (:func:`eliot_lo.io.config.load_tree`).

    For ``eliot odometry`` the mapping holds the settings of the chosen method (or is a
    results folder's ``config.yaml``); for ``eliot benchmark`` it maps method names to their
    settings.
    """
    from eliot_lo.io.config import load_tree

    path = Path(path)
    if not path.is_file():
        raise EliotError("config file not found", path=path)
    return load_tree(path, "method config")


def default_settings(method: str) -> dict[str, Any]:
    """Every setting of ``method`` when none is given, as plain YAML / JSON values (what
    ``eliot config METHOD`` prints): the settings :func:`resolve` gives without a file or
    flags (one CPU thread; a learned method with the shipped weights, :class:`EliotError`
    when there are none), each field of the method's config class, nested sections
    included. Given back as the settings file of ``method`` (``resolve(method, FILE)``,
    ``eliot odometry -m METHOD --config FILE``) they resolve to the same settings."""
    name, config = resolve(method)
    settings = config.model_dump(mode="json")
    factory = METHOD_TABLE[name].factory
    if isinstance(factory, _FrameToFrame):  # the method's name fixes its registration
        settings["registration"] = factory.registration
    return settings
