"""Opening an onnxruntime session for any detector: providers, threads and the start-up error type."""

from __future__ import annotations

import logging
from pathlib import Path

import onnxruntime as ort

from shared.config import ConfigError

log = logging.getLogger(__name__)

# Providers tried in this order when the caller asks for "auto".
PREFERRED_PROVIDERS = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")


class ModelContractError(ConfigError):
    """The model file is not one the perception service can run; the message names the part. A
    ConfigError, so ``timesight perception`` exits 2 with the message, as for any unusable setting."""


def resolve_providers(requested: list[str] | None, available: list[str] | None = None) -> list[str]:
    """onnxruntime providers to use: CPU when ``requested`` is None, the best available for ``["auto"]``.

    Requested providers this onnxruntime build lacks are dropped with a warning; CPU always comes last
    as the fallback.
    """
    have = list(ort.get_available_providers() if available is None else available)
    if requested is None:
        wanted: list[str] = ["CPUExecutionProvider"]
    elif requested == ["auto"]:
        wanted = [p for p in PREFERRED_PROVIDERS if p in have]
    else:
        wanted = []
        for p in requested:
            if p in have:
                wanted.append(p)
            else:
                log.warning("onnxruntime provider %s is not available here (have %s); skipped", p, have)
    if "CPUExecutionProvider" in wanted:
        wanted.remove("CPUExecutionProvider")
    return [*wanted, "CPUExecutionProvider"]


def open_session(
    path: Path, providers: list[str] | None = None, intra_op_threads: int = 2, spinning: bool = False
) -> ort.InferenceSession:
    """An onnxruntime session over ``path`` (blocks while the graph is optimised).

    ``providers``: None = CPU; ``["auto"]`` = TensorRT/CUDA when this onnxruntime has them; else the
    listed names that are available, CPU last. ``spinning``: onnxruntime's pool threads busy-wait for
    work between and after runs (its default). Off here: at perception's 10 frames/s the shipped model
    kept a whole core busy with it (0.3 of a core without), taking it from the services beside it.
    Raises ModelContractError when the file is missing or is not a loadable ONNX graph.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelContractError(f"model file {path} does not exist")
    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.intra_op_num_threads = intra_op_threads
    options.inter_op_num_threads = 1
    options.log_severity_level = 3  # Mask R-CNN exports warn about their loop outputs' shapes on every load
    options.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
    try:
        return ort.InferenceSession(str(path), options, providers=resolve_providers(providers))
    except Exception as e:  # onnxruntime raises its own untyped errors for unreadable graphs
        raise ModelContractError(f"model file {path} is not a loadable ONNX model: {e}") from e
