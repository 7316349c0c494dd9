"""OnnxRunner: the NetworkRunner of runtime onnxruntime, over files of the engine.onnx_format
that engine.onnx_export writes (this module does not import the exporter).

Provider: the first of TensorRT, CUDA and CPU that onnxruntime has (TensorRT and CUDA only when
the engine's device is not cpu); `provider` names the one the sessions got. Precision is fp32,
except TensorRT with precision fp16 (its fp16 kernels). Threads: `threads` intra-op threads per
session (the engine passes the CPUs the process may use, engine.placement); on the CPU
provider they sleep between nodes rather than spin (SPIN_ENTRY). A session is
opened when a pass first needs its model (load opens those of the config's passes). Tensors go
torch -> numpy -> torch through host memory on the CPU provider; on CUDA and TensorRT they
stay on the device (`bind`: IOBinding to device buffers reused across frames,
engine.ort_binding). TensorRT: one session per input shape, its engine built for exactly that
shape (an explicit min = opt = max profile) and cached under a key of the weights, the file,
the shape, the precision and the TensorRT version (engine.feeds); `fixed_batch` makes the
engine pad its last patch batch, so each graph sees one shape per camera; `prepare` builds
them all for a camera before its first frame.

Every refusal (BackendError, ConfigError) carries `short`, a one-line reason that runtime auto
shows when it runs torch instead (engine.engine.choose_runner).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from orstereo_ros.engine.config import EngineConfig
from orstereo_ros.engine.feeds import (
    Feed,
    frame_feeds,
    tensorrt_cache_dir,
    tensorrt_options,
    tensorrt_version,
)
from orstereo_ros.engine.onnx_format import (
    DEFAULT_ONNX_DIR,
    INPUTS,
    MODEL_NAMES,
    OUTPUTS,
    ModelInfo,
    export_command,
    model_paths,
    weights_sha256,
)
from orstereo_ros.engine.ort_binding import BoundPass
from orstereo_ros.engine.runners import NetworkOutputs
from orstereo_ros.errors import BackendError, ConfigError

__all__ = ['PROVIDER_ORDER', 'SPIN_ENTRY', 'OnnxRunner', 'choose_providers',
           'import_onnxruntime', 'short_reason']

PROVIDER_ORDER = ('TensorrtExecutionProvider', 'CUDAExecutionProvider', 'CPUExecutionProvider')
SPIN_ENTRY = 'session.intra_op.allow_spinning'


def _refusal(kind: type[Exception], message: str, short: str) -> Exception:
    """`kind(message)` with `short` (the one-line reason runtime auto shows)."""
    err = kind(message)
    err.short = short
    return err


def short_reason(err: BaseException) -> str:
    """The one-line reason of a refusal of this module (its message where it has none)."""
    return getattr(err, 'short', None) or str(err).splitlines()[0]


def import_onnxruntime() -> Any:
    """The onnxruntime module.

    Raises:
        BackendError: not installed (names the setting and how to install it).
    """
    try:
        import onnxruntime
    except ImportError as err:
        raise _refusal(BackendError, f'runtime onnxruntime needs the onnxruntime package, '
                       f'which cannot be imported ({err}): pip install onnxruntime '
                       f'(onnxruntime-gpu for CUDA/TensorRT, the JetPack wheel on a Jetson), '
                       f'or set runtime: torch', 'onnxruntime is not installed') from err
    return onnxruntime


def choose_providers(available: Sequence[str], gpu: bool) -> list[str]:
    """The providers to ask for, best first: PROVIDER_ORDER among `available` (TensorRT and
    CUDA only with `gpu`); onnxruntime places each node on the first that runs it.

    Raises:
        BackendError: none of them is available.
    """
    order = PROVIDER_ORDER if gpu else PROVIDER_ORDER[2:]
    chosen = [p for p in order if p in available]
    if not chosen:
        raise _refusal(BackendError, f'onnxruntime offers none of {list(order)} (it has '
                       f'{list(available)})', f'onnxruntime offers none of {list(order)}')
    return chosen


def _cache_dir() -> Path:
    base = os.environ.get('XDG_CACHE_HOME') or Path.home() / '.cache'
    return Path(base) / 'orstereo_ros' / 'tensorrt'


def _provider_options(name: str, device_id: int, fp16: bool) -> dict[str, Any]:
    if name == 'TensorrtExecutionProvider':
        # TensorRT sessions are per input shape, with engine.feeds.tensorrt_options (profile,
        # keyed cache) in place of these (OnnxRunner._trt_session)
        return {'device_id': device_id, 'trt_fp16_enable': fp16}
    if name == 'CUDAExecutionProvider':
        return {'device_id': device_id}
    return {}


def _read_info(path: Path, ort: Any) -> ModelInfo:
    """A file's ModelInfo, before any session is built (a TensorRT one can take minutes):
    with the onnx package when the process has it already, else an unoptimised CPU session
    (0.2 s a file here; importing onnx for it would take 1.4 s)."""
    onnx = sys.modules.get('onnx')
    if onnx is None:
        options = ort.SessionOptions()
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
        session = ort.InferenceSession(str(path), options, providers=['CPUExecutionProvider'])
        props = session.get_modelmeta().custom_metadata_map
    else:
        proto = onnx.load(str(path), load_external_data=False)
        props = {p.key: p.value for p in proto.metadata_props}
    return ModelInfo.from_metadata(props, path)


class _Model:
    """One file: its metadata and (once the checks passed) its session."""

    def __init__(self, path: Path, info: ModelInfo) -> None:
        self.path, self.info, self.session = path, info, None

    def open(self, ort: Any, options: Any, providers: list[str],
             provider_options: list[dict[str, Any]]) -> Any:
        """The session, opened on first use.

        Raises:
            BackendError: onnxruntime cannot open the file (names it).
        """
        if self.session is None:
            try:
                self.session = ort.InferenceSession(str(self.path), sess_options=options,
                                                    providers=providers,
                                                    provider_options=provider_options)
            except Exception as err:  # onnxruntime's own (pybind) exception types
                raise _refusal(BackendError, f'onnxruntime cannot open {self.path}: {err}',
                               f'onnxruntime cannot open {self.path.name}') from err
        return self.session

    def fits(self, shape: torch.Size) -> bool:
        return self.info.shapes == 'dynamic' or (tuple(shape[-2:]) == self.info.size and (
            self.info.batch is None or shape[0] == self.info.batch))


class OnnxRunner:
    """NetworkRunner over the ONNX models of one folder (phase1.onnx, refine.onnx,
    refine_phase1.onnx), all exported from the engine's weights.

    Attributes:
        runtime: 'onnxruntime'.
        provider: the execution provider the sessions run on, e.g. 'CPUExecutionProvider'
            (the first one asked for until a session is open).
        precision: 'fp32', or 'fp16' with TensorRT and precision fp16.
        threads: intra-op threads of each session (None: onnxruntime's default).
        folder: the models' folder.
        fixed_batch: one shape per graph wanted (TensorRT, or static models in the folder):
            the engine pads its last patch batch to patch_batch.
        bind: IOBinding to buffers on the device (CUDA and TensorRT), else numpy feeds.
    """

    runtime = 'onnxruntime'

    def __init__(self, models: list[_Model], device: torch.device, provider: str,
                 precision: str, folder: Path, weights: Path) -> None:
        self.models, self.device, self.provider = models, device, provider
        self.precision, self.folder, self.weights = precision, folder, weights
        self.threads: int | None = None
        self._open_args: tuple[Any, ...] | None = None  # set by load
        self.fixed_batch, self.bind = False, False
        self._trt: tuple[int, bool, str] | None = None  # TensorRT: device id, fp16, weights sha
        self._trt_sessions: dict[tuple[Path, tuple[Any, ...]], Any] = {}
        self._bound: dict[tuple[int, tuple[Any, ...]], BoundPass] = {}

    @classmethod
    def load(cls, config: EngineConfig, device: torch.device, weights_path: Path | None,
             threads: int | None = None) -> OnnxRunner:
        """The models of config.onnx_dir (default: the ones shipped with the weights), after
        checking that they were exported from `weights_path` for the config's iterations;
        the sessions of the config's passes are open, with `threads` intra-op threads.

        Raises:
            BackendError: onnxruntime not installed, none of its providers usable, or a file
                it cannot open.
            ConfigError: no such folder or no models in it; models of other weights or for
                other iteration counts (the message names both and the export command).
        """
        ort = import_onnxruntime()
        folder = Path(config.onnx_dir) if config.onnx_dir else DEFAULT_ONNX_DIR
        if weights_path is None:
            raise _refusal(ConfigError, 'runtime onnxruntime checks its models against the '
                           'weights file: build the engine with StereoEngine.from_checkpoint',
                           'no weights file to check the ONNX models against')
        weights_path = Path(weights_path)
        redo = export_command(weights_path, folder, config.phase1_iterations,
                              config.phase2_iterations)
        if not folder.is_dir():
            raise _refusal(ConfigError, f'onnx_dir {folder}: no such folder; export the '
                           f'models with {redo}', f'no folder {folder}')
        paths = model_paths(folder)
        if not paths:
            raise _refusal(ConfigError, f'onnx_dir {folder} holds no exported models ('
                           f'{", ".join(MODEL_NAMES)}.onnx); export them with {redo}',
                           f'no ONNX models in {folder}')
        gpu = config.device != 'cpu'
        providers = choose_providers(ort.get_available_providers(), gpu)
        fp16 = providers[0] == 'TensorrtExecutionProvider' and config.precision == 'fp16'
        device_id = (device.index or 0) if device.type == 'cuda' else \
            int(config.device.partition(':')[2] or 0)
        options = ort.SessionOptions()
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        options.log_severity_level = 3  # errors only: node placement notes are not news
        if threads is not None:
            options.intra_op_num_threads = threads
        if providers[0] == 'CPUExecutionProvider':
            # Threads that wait for the next node sleep instead of spinning: on CPUs shared
            # with other work (a node's other threads, a training job), a spinning thread
            # takes the core a preempted peer needs, and each node waits for its slowest
            # shard. The same outputs (only the waiting changes); 4K refine batches were
            # 16 % faster on this 2-core machine under load (docs/BENCHMARKS.md).
            options.add_session_config_entry(SPIN_ENTRY, '0')
        sha = weights_sha256(weights_path)
        models = []
        for path in paths:
            info = _read_info(path, ort)
            if info.weights_sha256 != sha:
                raise _refusal(
                    ConfigError,
                    f'{path} was exported from weights {info.weights_file} (sha256 '
                    f'{info.weights_sha256[:12]}), not from the engine\'s {weights_path} '
                    f'(sha256 {sha[:12]}): export them again with {redo}',
                    f'the ONNX models in {folder} are of other weights ({path.name}: '
                    f'{info.weights_file}, sha256 {info.weights_sha256[:12]}; the weights\' '
                    f'{sha[:12]})')
            models.append(_Model(path, info))
        runner = cls(models, device, providers[0], 'fp16' if fp16 else 'fp32', folder,
                     weights_path)
        runner.threads = threads
        runner._open_args = (ort, options, providers,
                             [_provider_options(p, device_id, fp16) for p in providers])
        used = runner.check(config)
        trt = providers[0] == 'TensorrtExecutionProvider'
        runner._trt = (device_id, fp16, sha) if trt else None
        runner.fixed_batch = trt or any(m.info.shapes == 'static' for m in models)
        runner.bind = device.type == 'cuda' and providers[0] != 'CPUExecutionProvider'
        if trt:  # sessions per input shape, opened by prepare or the first pass of each
            return runner
        for m in used:
            m.open(*runner._open_args)
        # what the sessions got: onnxruntime drops a provider whose libraries do not load
        opened = next(m.session for m in models if m.session is not None)
        runner.provider = opened.get_providers()[0]
        return runner

    def check(self, config: EngineConfig) -> list[_Model]:
        """That a model serves each pass `config` runs: the refiner at phase2_iterations, and
        phase 1 at phase1_iterations (the refiner for initializer sgbm, else phase1.onnx),
        and that fixed-shape models were exported for its patch_size and phase1_width.
        Returns those models.

        Raises:
            ConfigError: see _select.
        """
        for m in self.models:
            for name in ('patch_size', 'phase1_width'):
                exported = m.info.settings[name]
                if m.info.shapes == 'fixed' and exported != getattr(config, name):
                    raise _refusal(ConfigError, f'{m.path} has fixed shapes for {name} '
                                   f'{exported}, the engine runs {name} '
                                   f'{getattr(config, name)}: set it to {exported} or export '
                                   f'with dynamic shapes (the default)',
                                   f'{m.path.name} has fixed shapes for {name} {exported}, '
                                   f'not {getattr(config, name)}')
        graph = 'refine' if config.initializer == 'sgbm' else 'phase1'
        used = [self._select('refine', config.phase2_iterations, None, 'phase2_iterations'),
                self._select(graph, config.phase1_iterations, None, 'phase1_iterations')]
        return list(dict.fromkeys(used))

    def _select(self, graph: str, iters: int, shape: torch.Size | None,
                setting: str = 'phase1_iterations or phase2_iterations') -> _Model:
        """The first model of `graph` exported for `iters` iterations that takes `shape`.

        Raises:
            ConfigError: none (names what the folder holds and what was asked for).
        """
        of_graph = [m for m in self.models if m.info.graph == graph]
        if not of_graph:
            need = 'initializer network' if graph == 'phase1' else 'every configuration'
            raise _refusal(ConfigError, f'onnx_dir {self.folder} has no {graph} model ({need} '
                           f'needs it): export it with '
                           f'{export_command(self.weights, self.folder)}',
                           f'no {graph} model in {self.folder}')
        matching = [m for m in of_graph if m.info.iterations == iters]
        if not matching:
            have = ', '.join(f'{m.path.name}: {m.info.iterations}' for m in of_graph)
            raise _refusal(ConfigError, f'the {graph} models of {self.folder} were exported '
                           f'for other RRU iterations ({have}) than the {iters} the engine '
                           f'runs ({setting} {iters}): export them for it '
                           f'(--phase1-iterations, --phase2-iterations) or set {setting} to '
                           f'the exported value',
                           f'the ONNX {graph} models are for other RRU iterations ({have}) '
                           f'than {setting} {iters}')
        # for a shape, a camera's static models first (export --camera wrote them for it);
        # without one (the checks at load), the others first
        for m in sorted(matching, key=lambda m: (m.info.shapes == 'static') == (shape is None)):
            if shape is None or m.fits(shape):
                return m
        sizes = ', '.join(f'{m.path.name}: {"" if m.info.batch is None else f"{m.info.batch}x"}'
                          f'{m.info.size[0]}x{m.info.size[1]}' for m in matching)
        raise ConfigError(f'the {graph} models of {self.folder} have fixed input sizes '
                          f'({sizes}), not {shape[-2]}x{shape[-1]}: export with dynamic '
                          f'shapes (the default) or for this camera (--camera WxH)')

    def _run(self, graph: str, iters: int, args: tuple[torch.Tensor, ...]) -> NetworkOutputs:
        model = self._select(graph, iters, args[0].shape)
        b, _, h, w = args[0].shape
        feed = Feed(graph, iters, b, h, w, '')
        if self._trt is not None:
            session = self._trt_session(model, feed)
        else:
            session = model.session if model.session is not None else \
                model.open(*self._open_args)
        if self.bind:
            return self._binding(session, feed).run(args)
        inputs = {name: x.detach().to('cpu', torch.float32).contiguous().numpy()
                  for name, x in zip(INPUTS[graph], args, strict=True)}
        outs = session.run(list(OUTPUTS), inputs)
        return tuple(torch.from_numpy(o).to(self.device) for o in outs)

    def tensorrt_provider_options(self, model: _Model, feed: Feed) -> list[dict[str, Any]]:
        """The provider options of the TensorRT session of `model` for `feed`: TensorRT's
        (engine.feeds.tensorrt_options: the profile of exactly that shape, the engine cache of
        its key), then the fallbacks' as load set them."""
        _, _, providers, provider_options = self._open_args
        device_id, fp16, sha = self._trt
        cache = tensorrt_cache_dir(_cache_dir(), feed, sha, weights_sha256(model.path), fp16,
                                   tensorrt_version())
        trt = tensorrt_options(feed, cache, device_id, fp16, model.info.shapes == 'static')
        return [trt if p == 'TensorrtExecutionProvider' else o
                for p, o in zip(providers, provider_options, strict=True)]

    def _trt_session(self, model: _Model, feed: Feed) -> Any:
        """The TensorRT session of `model` for `feed`'s shape, opened on first use (its engine
        built, or loaded from the cache).

        Raises:
            BackendError: onnxruntime cannot open the file (names it).
        """
        key = (model.path, feed.key)
        if key not in self._trt_sessions:
            ort, options, providers, _ = self._open_args
            provider_options = self.tensorrt_provider_options(model, feed)
            Path(provider_options[0]['trt_engine_cache_path']).mkdir(parents=True,
                                                                     exist_ok=True)
            try:
                session = ort.InferenceSession(str(model.path), sess_options=options,
                                               providers=providers,
                                               provider_options=provider_options)
            except Exception as err:  # onnxruntime's own (pybind) exception types
                raise _refusal(BackendError, f'onnxruntime cannot open {model.path}: {err}',
                               f'onnxruntime cannot open {model.path.name}') from err
            self._trt_sessions[key] = session
            # what the session got: onnxruntime drops a provider whose libraries do not load
            self.provider = session.get_providers()[0]
        return self._trt_sessions[key]

    @property
    def bindings(self) -> tuple[BoundPass, ...]:
        """The IOBindings made so far (with `bind`), one per session and input shape."""
        return tuple(self._bound.values())

    def _binding(self, session: Any, feed: Feed) -> BoundPass:
        """The IOBinding of `session` for `feed`'s shape (made once, reused across frames)."""
        key = (id(session), feed.key)
        if key not in self._bound:
            self._bound[key] = BoundPass(session, feed.shapes, OUTPUTS, self.device)
        return self._bound[key]

    def prepare(self, height: int, width: int, config: EngineConfig) -> dict[Feed, float]:
        """Open the sessions (TensorRT: build or load each engine) and bindings of the passes
        an H x W frame runs with `config` (engine.feeds.frame_feeds), one pass each on zeros;
        returns the seconds of each (the engine build, for TensorRT without a cached one).
        Frames after it feed these shapes only.

        Raises:
            ConfigError, BackendError: as a pass would.
        """
        seconds = {}
        for feed in frame_feeds(height, width, config, self.fixed_batch):
            t = time.perf_counter()
            zeros = tuple(torch.zeros(s, device=self.device) for s in feed.shapes.values())
            with torch.inference_mode():
                self._run(feed.graph, feed.iterations, zeros)
            seconds[feed] = time.perf_counter() - t
        return seconds

    def phase1(self, left: torch.Tensor, right: torch.Tensor, iters: int) -> NetworkOutputs:
        return self._run('phase1', iters, (left, right))

    def refine(self, left: torch.Tensor, warped_right: torch.Tensor, d_init: torch.Tensor,
               occ_prob: torch.Tensor, iters: int) -> NetworkOutputs:
        return self._run('refine', iters, (left, warped_right, d_init, occ_prob))
