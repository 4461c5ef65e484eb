"""The scorer's per-candidate branch on ONNX Runtime: the same graph as ``PMAPModel.score_candidates``, faster.

``PMAPModel.score_candidates`` (float32 PyTorch, eager) is the reference. ``OnnxCandidateGraph`` exports that
branch, for one decision's context (batch 1) and any number of candidates N, with the legacy TorchScript
exporter and runs it with ONNX Runtime's CPU provider (``pip install -e .[onnx]``). Why it wins on the CPU
(``benchmarks/results/scorer_fast.md``): the work is ~250 small operators on 256-wide tensors, and ONNX
Runtime fuses the element-wise ones (GELU, LayerNorm, GroupNorm, the residual adds) into its GEMMs and
convolutions and pays less per operator. The measured alternatives (int8 dynamic quantisation of the linear
layers, in torch and in ONNX Runtime; ``torch.compile``) are in the same report, with why they lost.

What the exported graph fixes and what stays free:

- **dynamic**: the number of candidates N, the number of instruction tokens, the candidates' lengths;
- **fixed per graph**: the number of sub-trajectory tokens ``S = ceil(T_max / L)`` (the S4 Toeplitz matrix,
  cached at inference, is a constant of size ``8 S L``) and which context tensors exist (set by the config).
  One graph is exported per ``S`` on first use (about 1-3 s) and kept. Trajectories are edge-padded to
  ``S L`` waypoints first, which is what ``mtf.pad_to_segments`` does anyway: the result is the same.

Every new graph is checked against the eager branch on the inputs it was exported from; a graph that
disagrees (max |logit difference| above ``CHECK_ATOL``) is not used, and the eager branch is used instead.

``OnnxDecisionGraph`` is the whole decision in one graph: ``PMAPModel.encode_context`` (the image CNN, the text
projections, TCI's keys and values, the text heads) and then the per-candidate branch, for the trained CNN image
encoder. ``PMAPScorer.prepare_score`` builds its inputs (the resized image, the instruction's tokens, the padded
trajectories) on the caller's thread and returns the run, which is one ONNX Runtime call that holds no interpreter
lock. Why that matters: the decision scores on a second thread while the feasibility checker runs in Python on
the first, and a thread that needs the interpreter lock back waits up to ``sys.getswitchinterval()`` (5 ms) each
time. The eager context is about a hundred PyTorch operators, each giving the lock up and taking it back, so
beside the checker both ran two to three times slower (``benchmarks/results/decision.md``); one call gives it up once.
"""

from __future__ import annotations

import importlib.util
import io
import logging
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import nn

from reranker.scorer.layers import Memory, Queries
from reranker.scorer.tci import TCIContext

log = logging.getLogger(__name__)

BACKENDS = ("auto", "eager", "onnx")  # auto: onnx when onnxruntime is installed, else eager
OPSET = 17  # grid_sample needs >= 16
CHECK_ATOL = 1e-3  # [logit] a new graph's agreement with the eager branch on its own export inputs

# The context tensors the per-candidate branch reads (TCI.forward, the glimpses, the attribute gate).
CONTEXT_FIELDS = ("mem_it.k", "mem_it.v", "mem_it.mask", "q_itl.x", "q_itl.q", "q_itl.mask",
                  "mem_itl.k", "mem_itl.v", "mem_itl.mask", "glimpse_source", "text_colour", "text_category",
                  "text_intent")
SEQ_AXIS = {"k": 2, "v": 2, "mask": 1, "x": 1, "q": 2}  # the token axis of each Memory / Queries tensor


def onnx_available() -> bool:
    return importlib.util.find_spec("onnxruntime") is not None and importlib.util.find_spec("onnx") is not None


def resolve_backend(backend: str) -> str:
    """``auto`` -> ``onnx`` when onnxruntime is installed, else ``eager``; a bad name raises ValueError."""
    if backend not in BACKENDS:
        raise ValueError(f"scorer backend must be one of {BACKENDS}; got {backend!r}")
    if backend == "auto":
        return "onnx" if onnx_available() else "eager"
    if backend == "onnx" and not onnx_available():
        raise ValueError("scorer backend 'onnx' needs onnxruntime and onnx: pip install -e .[onnx]")
    return backend


def context_tensors(ctx: TCIContext) -> dict[str, torch.Tensor]:
    """The present ``CONTEXT_FIELDS`` of ``ctx`` by name (a missing Memory / mask / field is left out)."""
    out: dict[str, torch.Tensor | None] = {}
    for holder in ("mem_it", "q_itl", "mem_itl"):
        obj = getattr(ctx, holder)
        for part in (("k", "v", "mask") if holder.startswith("mem") else ("x", "q", "mask")):
            out[f"{holder}.{part}"] = None if obj is None else getattr(obj, part)
    out["glimpse_source"] = ctx.glimpse_source
    if ctx.text_attributes is not None:
        (out["text_colour"], out["text_category"]), _ = ctx.text_attributes
    out["text_intent"] = ctx.text_intent
    return {k: v for k, v in out.items() if v is not None}


def context_from_tensors(t: dict[str, torch.Tensor]) -> TCIContext:
    """The inverse of ``context_tensors`` (the fields the per-candidate branch does not read stay None)."""
    def memory(h):
        return Memory(t[f"{h}.k"], t[f"{h}.v"], t.get(f"{h}.mask")) if f"{h}.k" in t else None

    q = Queries(t["q_itl.x"], t["q_itl.q"], t.get("q_itl.mask")) if "q_itl.x" in t else None
    attrs = ((t["text_colour"], t["text_category"]), None) if "text_colour" in t else None
    return TCIContext(None, None, None, mem_it=memory("mem_it"), q_itl=q, mem_itl=memory("mem_itl"),
                      glimpse_source=t.get("glimpse_source"), text_attributes=attrs, text_intent=t.get("text_intent"))


class _Branch(nn.Module):
    """``score_candidates`` on flat tensors (what the exporter traces); lengths are validated by the caller."""

    def __init__(self, model: Any, names: tuple[str, ...]) -> None:  # a PMAPModel (its module imports this one)
        super().__init__()
        self.model, self.names = model, names

    def forward(self, x_trj: torch.Tensor, lengths: torch.Tensor, *ctx: torch.Tensor) -> torch.Tensor:
        return self.model._branch_logits(context_from_tensors(dict(zip(self.names, ctx, strict=True))), x_trj, lengths)


class OnnxCandidateGraph:
    """``PMAPModel.score_candidates`` for batch-1 contexts on ONNX Runtime, one exported graph per ``S``."""

    def __init__(self, model: Any, threads: int | None = None) -> None:
        self.model = model  # a PMAPModel (reranker.scorer.model imports this module)
        self.threads = int(threads or torch.get_num_threads())
        self.L = model.cfg.model.mtf.segment_length
        self._graphs: dict[tuple, Any] = {}  # (S, context names, weights) -> InferenceSession or None (rejected)
        self._params = list(model.parameters())  # their versions key the graphs: new weights, new graph

    def supports(self, ctx: TCIContext, x_trj: torch.Tensor) -> bool:
        """A batch-1 context on the CPU in eval mode, and an S4 that convolves by its Toeplitz matrix (the FFT
        path of long trajectories has no ONNX export)."""
        return ctx.batch_size == 1 and exportable(self.model, x_trj, self.L)

    def __call__(self, ctx: TCIContext, x_trj: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """Logits (N, 2) of ``x_trj`` (N, T_max, J) with ``lengths`` (N,) (validated) against ``ctx`` (batch 1)."""
        tensors = context_tensors(ctx)
        S = -(-x_trj.shape[1] // self.L)
        x = pad_steps(x_trj, S * self.L)  # (N, S L, J): what pad_to_segments reads, so the result is the same
        key = (S, tuple(tensors), weights_version(self._params))  # new weights: new graph
        if key not in self._graphs:
            self._graphs[key] = self._export(tensors, x, lengths)
        sess = self._graphs[key]
        if sess is None:  # rejected at export: the eager branch
            return self.model._branch_logits(ctx, x_trj, lengths)
        feed = {"x_trj": x.numpy(), "lengths": lengths.numpy()}
        feed.update({_onnx_name(k): v.numpy() for k, v in tensors.items()})
        return torch.from_numpy(sess.run(None, feed)[0])  # (N, 2)

    def _export(self, tensors: dict[str, torch.Tensor], x: torch.Tensor, lengths: torch.Tensor):
        """An ONNX Runtime session of the branch, or None (logged) when it cannot be exported or disagrees."""
        try:
            return self._export_checked(tensors, x, lengths)
        except Exception as e:  # noqa: BLE001 - an operator without an ONNX export: the eager branch serves
            log.warning("the ONNX scorer graph (S = %d) could not be built (%s: %s); using eager",
                        x.shape[1] // self.L, type(e).__name__, e)
            return None

    def _export_checked(self, tensors: dict[str, torch.Tensor], x: torch.Tensor, lengths: torch.Tensor):
        names = tuple(tensors)
        # Trace with N = 2 so that every batch-1-context broadcast (``layers.attend``) takes its N > 1 path.
        x2, l2 = x[:1].expand(2, -1, -1).clone(), lengths[:1].expand(2).clone()
        args = (x2, l2, *tensors.values())
        inputs = ["x_trj", "lengths", *(_onnx_name(k) for k in names)]
        dynamic = {"x_trj": {0: "N"}, "lengths": {0: "N"}, "logits": {0: "N"}}
        for k in names:
            part = k.rsplit(".", 1)[-1]
            if part in SEQ_AXIS:
                dynamic[_onnx_name(k)] = {SEQ_AXIS[part]: f"tokens_{k.split('.')[0]}"}
        branch = _Branch(self.model, names).eval()
        buf = io.BytesIO()
        with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", torch.jit.TracerWarning)  # shape-dependent branches: checked below
            warnings.simplefilter("ignore", DeprecationWarning)  # the legacy exporter, chosen: dynamo needs onnxscript
            args = tuple(a.clone() for a in args)  # the exporter traces ordinary tensors
            ref = branch(*args)
            # buf: torch documents a file-like f, its annotation names only paths
            torch.onnx.export(branch, args, buf, input_names=inputs,  # type: ignore[arg-type]
                              output_names=["logits"], opset_version=OPSET, dynamic_axes=dynamic, dynamo=False)
        sess = _session(buf.getvalue(), self.threads)
        out = sess.run(None, {n: a.numpy() for n, a in zip(inputs, args, strict=True)})[0]
        err = float((torch.from_numpy(out) - ref).abs().max())
        if not err <= CHECK_ATOL:
            log.warning("the ONNX scorer graph (S = %d) disagrees with the eager one by %.3g logits; using eager",
                        x.shape[1] // self.L, err)
            return None
        return sess


def weights_version(params: list[torch.Tensor]) -> tuple[int, ...]:
    """Changes whenever a parameter is written in place (``load_state_dict``, an optimiser step)."""
    return tuple(p._version for p in params)


def exportable(model: Any, x_trj: torch.Tensor, L: int) -> bool:
    """``x_trj`` on the CPU, ``model`` in eval mode, and an S4 that convolves by its Toeplitz matrix at this
    length (the FFT path of long trajectories has no ONNX export)."""
    s4 = model.cfg.model.mtf.s4
    T = -(-x_trj.shape[1] // L) * L
    toeplitz = s4.conv_mode == "toeplitz" or (s4.conv_mode == "auto" and T <= s4.toeplitz_max_len)
    return x_trj.device.type == "cpu" and not model.training and (toeplitz or not model.cfg.model.mtf.use_s4)


def _session(onnx_bytes: bytes, threads: int):
    """A CPU ONNX Runtime session on ``threads`` intra-op threads whose idle threads yield the core."""
    # ONNX Runtime is optional (the [onnx] extra): imported on use
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads, so.inter_op_num_threads = threads, 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")  # idle threads yield the core
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(onnx_bytes, so, providers=["CPUExecutionProvider"])


class _Decision(nn.Module):
    """``encode_context`` then ``_branch_logits`` on flat tensors (what the exporter traces)."""

    def __init__(self, model: Any) -> None:
        super().__init__()
        self.model = model

    def forward(self, image: torch.Tensor, txt: torch.Tensor, txt_mask: torch.Tensor, x_trj: torch.Tensor,
                lengths: torch.Tensor, *raw: torch.Tensor) -> torch.Tensor:
        ctx = self.model.encode_context(image, txt, txt_mask, raw[0] if raw else None)
        return self.model._branch_logits(ctx, x_trj, lengths)


class OnnxDecisionGraph:
    """One decision (``encode_context`` + ``score_candidates``) on ONNX Runtime, one exported graph per ``S``.

    ``prepare`` takes torch tensors on the caller's thread and returns the run: a call that feeds numpy arrays to
    one ``InferenceSession.run`` (which gives the interpreter lock up for its whole length) and returns the
    logits (N, 2) as numpy. Dynamic: N, the instruction's token count, the candidates' lengths."""

    INPUTS = ("image", "txt", "txt_mask", "x_trj", "lengths", "raw")
    CHECK_N = 8  # candidates a new graph is checked on against the eager one
    CHUNK = 64  # candidates per run: a decision's peak memory stays within MEMORY_BOUND_MIB at N = 256, T = 256

    def __init__(self, model: Any, threads: int | None = None) -> None:
        self.model = model
        self.threads = int(threads or torch.get_num_threads())
        self.L = model.cfg.model.mtf.segment_length
        self._graphs: dict[tuple, Any] = {}  # (S, weights) -> InferenceSession or None (rejected: eager)
        self._params = list(model.parameters())

    def supports(self, x_trj: torch.Tensor) -> bool:
        """The trained CNN image encoder (a frozen encoder's features come from outside the model) and an
        exportable branch (``exportable``)."""
        return self.model.image_encoder is not None and exportable(self.model, x_trj, self.L)

    def prepare(self, image: torch.Tensor, txt: torch.Tensor, txt_mask: torch.Tensor, x_trj: torch.Tensor,
                lengths: torch.Tensor, raw: torch.Tensor | None) -> Callable[[], np.ndarray] | None:
        """The run for uint8 ``image`` (1, h, w, 3) at the CNN's size, text (1, S_txt, D) and (1, S_txt), raw
        trajectories ``x_trj`` (N, T_max, J) with validated ``lengths`` (N,), and the full-resolution uint8
        ``raw`` image (1, H, W, 3) the glimpses crop from (None without glimpses); None when this graph is
        rejected (the caller scores eagerly). Exports (and checks) the graph on first use of its ``S``."""
        S = -(-x_trj.shape[1] // self.L)
        x = pad_steps(x_trj, S * self.L)
        args = [image, txt, txt_mask, x, lengths] + ([raw] if raw is not None else [])
        key = (S, weights_version(self._params))
        if key not in self._graphs:
            self._graphs[key] = self._export(args)
        sess = self._graphs[key]
        if sess is None:
            return None
        feed = {name: a.numpy() for name, a in zip(self.INPUTS, args, strict=False)}
        N, c = len(x), self.CHUNK
        if N <= c:
            return lambda: sess.run(None, feed)[0]  # (N, 2)
        # more candidates than a chunk: a run per chunk (each recomputes the context, ~1 ms), so that the
        # activations, and the memory the session keeps for them, stay those of a chunk
        feeds = [{**feed, "x_trj": feed["x_trj"][i: i + c], "lengths": feed["lengths"][i: i + c]}
                 for i in range(0, N, c)]
        return lambda: np.concatenate([sess.run(None, f)[0] for f in feeds])  # (N, 2)

    def _export(self, args: list[torch.Tensor]):
        try:
            return self._export_checked(args)
        except Exception as e:  # noqa: BLE001 - an operator without an ONNX export: the eager path serves
            log.warning("the ONNX decision graph (S = %d) could not be built (%s: %s); using eager",
                        args[3].shape[1] // self.L, type(e).__name__, e)
            return None

    def _export_checked(self, args: list[torch.Tensor]):
        names = list(self.INPUTS[: len(args)])
        # checked on (at most) the first CHECK_N candidates: the eager reference at a large N would hold all
        # their activations at once
        args = list(args)
        args[3], args[4] = args[3][: self.CHECK_N], args[4][: self.CHECK_N]
        # Trace with N = 2 so that every batch-1-context broadcast (``layers.attend``) takes its N > 1 path.
        x, lengths = args[3], args[4]
        traced = [a.clone() for a in args]
        traced[3], traced[4] = x[:1].expand(2, -1, -1).clone(), lengths[:1].expand(2).clone()
        dynamic = {"txt": {1: "tokens"}, "txt_mask": {1: "tokens"}, "x_trj": {0: "N"}, "lengths": {0: "N"},
                   "logits": {0: "N"}}
        graph = _Decision(self.model).eval()
        buf = io.BytesIO()
        with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", torch.jit.TracerWarning)  # shape-dependent branches: checked below
            warnings.simplefilter("ignore", DeprecationWarning)  # the legacy exporter, chosen: dynamo needs onnxscript
            # checked on the decision's own inputs and on one more (masked) instruction token: the dynamic axes.
            # The eager runs come first: they also fill the S4's kernel cache, which the trace then reads as a
            # constant (the kernel's complex arithmetic has no ONNX export).
            padded = list(args)
            padded[1] = torch.cat([args[1], torch.zeros_like(args[1][:, :1])], 1)
            padded[2] = torch.cat([args[2], torch.zeros_like(args[2][:, :1])], 1)
            checks = [(a, graph(*a)) for a in (args, padded)]
            # buf: torch documents a file-like f, its annotation names only paths
            torch.onnx.export(graph, tuple(a.clone() for a in traced), buf,  # type: ignore[arg-type]
                              input_names=names, output_names=["logits"], opset_version=OPSET, dynamic_axes=dynamic,
                              dynamo=False)
        sess = _session(buf.getvalue(), self.threads)
        for a, ref in checks:
            out = sess.run(None, {n: t.numpy() for n, t in zip(names, a, strict=True)})[0]
            err = float((torch.from_numpy(out) - ref).abs().max())
            if not err <= CHECK_ATOL:
                log.warning("the ONNX decision graph (S = %d) disagrees with the eager one by %.3g logits; using "
                            "eager", x.shape[1] // self.L, err)
                return None
        return sess


def pad_steps(x_trj: torch.Tensor, T: int) -> torch.Tensor:
    """Edge-pad (N, T_max, J) to (N, T, J) by repeating the last column (values past a length are never read)."""
    extra = T - x_trj.shape[1]
    if extra <= 0:
        return x_trj.contiguous()
    return torch.cat([x_trj, x_trj[:, -1:].expand(-1, extra, -1)], 1)


def _onnx_name(field: str) -> str:
    return field.replace(".", "_")
