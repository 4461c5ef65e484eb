"""Benchmark of the PMAP scorer's candidate scoring on this machine.

Without ``--checkpoint``: the random-weights latency table of ``reranker scorer-bench`` (d' and N sweep).

With ``--checkpoint DIR``: the fast paths of a real model (issue 18), on one thread, against the reference
(float32 eager PyTorch, the training graph: attribute heads on all K glimpses):

- **agreement** on recorded decisions with real inputs: the grounding benchmark's cached scenes (``--grounding``,
  their own candidates) and ``--vla-scenes`` seeded ``TabletopPanda-PickPlace-v0`` scenes with N = 64
  candidates of T = 64 waypoints from the VLA-like sampler (as ``bench_decision.py`` builds them; cached under
  ``outputs/benchmarks/``). Per variant: the share of decisions whose winner (argmax p) is the reference's,
  the largest |p - p_ref| raw and calibrated (``--temperature``, else the checkpoint's calibration, else 1) and
  the largest change of the logit margin;
- **latency** at N = 64 and 16, T = 64: per-call medians over ``--repeats`` rounds, the variants interleaved
  round by round in one process (so a change of machine load hits them all alike), on ``--timing-scenes`` of
  the VLA decisions; with the floor (the reference's FLOPs at the GEMM rate measured in the same run).

    .venv/bin/python benchmarks/bench_scorer.py --checkpoint reranker/checkpoints/default
        [--grounding data/grounding] [--vla-scenes 400] [--repeats 15] [--compile]
        [--report benchmarks/results/scorer_fast.md]
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

VLA_SEED = 9_100_000  # disjoint from the datasets', the studies' (0-99), tuning (2,000,000+) and grounding seeds
T = 64


def _machine() -> str:
    from reranker.scorer.bench import cpu_name

    return f"{cpu_name()}, {os.cpu_count()} cores"


def _int8_units() -> str:
    """What this CPU has for int8 dot products, from its /proc/cpuinfo flags (VNNI: one instruction a 4-way product)."""
    try:
        flags = next(line.split(":", 1)[1].split() for line in open("/proc/cpuinfo") if line.startswith("flags"))
    except (OSError, StopIteration):
        return "CPU flags unknown"
    vnni = [f for f in ("avx512_vnni", "avx_vnni", "amx_int8") if f in flags]
    return f"this CPU has {', '.join(vnni)}" if vnni else "this CPU has no VNNI: AVX2 int8 GEMMs gain little"


def vla_decisions(n_scenes: int, seed: int, N: int = 64) -> list[dict]:
    """``n_scenes`` decisions of N sampler candidates (T waypoints each), cached as npz + JSON (no pickle)."""
    import json

    from reranker.reports import REPORT_DIR

    path = REPORT_DIR / f"scorer_vla_decisions_s{seed}_n{n_scenes}_N{N}"
    if not path.with_suffix(".npz").exists():
        import gymnasium as gym

        import envs  # noqa: F401
        from policies.candidates import Observation
        from policies.vla_sampler import VLALikeSampler
        from reranker.trajectory import resample

        env, sampler = gym.make("TabletopPanda-PickPlace-v0").unwrapped, VLALikeSampler()
        images, texts, cands = [], [], []
        for k in range(n_scenes):
            env.reset(seed=seed + k)
            image = env.egocentric_image()
            obs = Observation.from_env(env, image)
            images.append(image)
            texts.append(env.current_task.instruction)
            cands.append(np.stack([resample(c.trajectory, T)
                                   for c in sampler.sample(obs, N, np.random.default_rng(seed + k))]))
            if (k + 1) % 50 == 0:
                print(f"  VLA scenes: {k + 1}/{n_scenes}", flush=True)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path.with_suffix(".npz"), images=np.stack(images), candidates=np.stack(cands))
        path.with_suffix(".json").write_text(json.dumps({"instructions": texts}))
    with np.load(path.with_suffix(".npz"), allow_pickle=False) as npz:
        arr = {k: npz[k] for k in npz.files}  # each array read once (an NpzFile decompresses it on every access)
    texts = json.loads(path.with_suffix(".json").read_text())["instructions"]
    return [{"image": arr["images"][i], "instruction": texts[i], "candidates": list(arr["candidates"][i]),
             "source": "vla"} for i in range(len(texts))]


def grounding_decisions(folder: Path) -> list[dict]:
    from benchmarks.bench_grounding import load_split

    out = []
    for path in sorted(folder.glob("*.json")):
        for s in load_split(path.with_suffix(""))["scenes"]:
            out.append({"image": s["image"], "instruction": s["instruction"], "candidates": s["candidates"],
                        "source": "grounding"})
    return out


def variants(scorer, include_compile: bool) -> dict:
    """name -> fn(ctx, x, lengths) -> logits (N, 2); ``reference`` first."""
    import torch

    from reranker.scorer.fast import OnnxCandidateGraph, onnx_available

    model = scorer.model
    out = {"reference": lambda ctx, x, lengths: model._logits(ctx, x, lengths)[0],
           "eager": model.score_candidates}
    if onnx_available():
        graph = OnnxCandidateGraph(model, threads=1)
        out["onnx"] = graph
        out["onnx-int8"] = _OnnxInt8(graph)
        if model.image_encoder is not None:
            out["onnx-decision"] = _DecisionGraph(scorer)
    q = copy.deepcopy(model)
    for mod in q.modules():  # the S4 kernel caches are rebuilt on the copy
        if hasattr(mod, "_cache"):
            mod._cache = None
    for name in ("mtf", "glimpse", "tci", "attributes"):  # the per-candidate modules; the context stays float32
        if getattr(q, name, None) is not None:
            setattr(q, name, torch.ao.quantization.quantize_dynamic(getattr(q, name), {torch.nn.Linear},
                                                                    dtype=torch.qint8))
    out["int8"] = q.eval().score_candidates
    if include_compile:
        out["compile"] = torch.compile(model.score_candidates)
    return out


class _DecisionGraph:
    """The whole decision on ONNX Runtime (``fast.OnnxDecisionGraph``, what ``PMAPScorer.score`` runs): the context
    from the image and instruction, then the candidates, in one run. It takes the decision's inputs
    (``takes_inputs``), and its time includes the context's."""

    takes_inputs = True

    def __init__(self, scorer) -> None:
        from reranker.scorer.fast import OnnxDecisionGraph

        self.scorer, self.graph = scorer, OnnxDecisionGraph(scorer.model, threads=1)

    def __call__(self, ctx, x, lengths, image, instruction):
        import torch

        txt, mask = self.scorer.extractor.text([instruction])
        small, raw = self.scorer.decision_images(torch.from_numpy(np.ascontiguousarray(image))[None])
        run = self.graph.prepare(small, txt, mask, x, lengths, raw)
        assert run is not None, "the ONNX decision graph was rejected (see the log)"
        return torch.from_numpy(run())


def _call(fn, ctx, x, lengths, image, instruction):
    """A variant on one decision: the context-taking ones get ``ctx``; ``takes_inputs`` ones the inputs too."""
    return fn(ctx, x, lengths, image, instruction) if getattr(fn, "takes_inputs", False) else fn(ctx, x, lengths)


class _OnnxInt8:
    """The ONNX graph with ONNX Runtime's dynamic int8 quantisation of its MatMul / Gemm weights."""

    def __init__(self, graph) -> None:
        self.graph, self.sessions = graph, {}

    def __call__(self, ctx, x, lengths):
        import onnx
        import onnxruntime as ort
        from onnxruntime.quantization import QuantType, quantize_dynamic

        S = -(-x.shape[1] // self.graph.L)
        found = [(k, s) for k, s in self.graph._graphs.items() if k[0] == S]
        if not found:
            self.graph(ctx, x, lengths)  # exports the float graph for this S
            found = [(k, s) for k, s in self.graph._graphs.items() if k[0] == S]
        key, sess = found[-1]
        if key not in self.sessions:
            import tempfile

            with tempfile.TemporaryDirectory() as d:
                src, dst = Path(d) / "f.onnx", Path(d) / "q.onnx"
                onnx.save(onnx.load_from_string(sess._model_bytes), src)
                quantize_dynamic(str(src), str(dst), weight_type=QuantType.QInt8,
                                 op_types_to_quantize=["MatMul", "Gemm"])
                so = ort.SessionOptions()
                so.intra_op_num_threads, so.inter_op_num_threads = 1, 1
                self.sessions[key] = ort.InferenceSession(str(dst), so, providers=["CPUExecutionProvider"])
        saved = self.graph._graphs[key]
        self.graph._graphs[key] = self.sessions[key]
        try:
            return self.graph(ctx, x, lengths)
        finally:
            self.graph._graphs[key] = saved


def agreement(scorer, fns: dict, decisions: list[dict], temperature: float) -> dict:
    import torch

    from reranker.scorer.data import pad_trajectories, resize_image
    from reranker.scorer.model import as_lengths
    from reranker.trajectory import as_batch

    size = tuple(scorer.image_size)
    stats = {k: {"n": 0, "same": 0, "dp": 0.0, "dp_cal": 0.0, "dmargin": 0.0} for k in fns if k != "reference"}
    for i, d in enumerate(decisions):
        img = resize_image(d["image"], size)
        ctx = scorer.context(img, d["instruction"])
        x, lengths = pad_trajectories(as_batch(d["candidates"]))
        lengths = as_lengths(lengths, x)
        with torch.inference_mode():
            out = {k: _call(fn, ctx, x, lengths, img, d["instruction"]).float() for k, fn in fns.items()}
        ref = out.pop("reference")
        m_ref = ref[:, 1] - ref[:, 0]
        for k, lg in out.items():
            m = lg[:, 1] - lg[:, 0]
            st = stats[k]
            st["n"] += 1
            st["same"] += int(int(m.argmax()) == int(m_ref.argmax()))
            st["dp"] = max(st["dp"], float((torch.sigmoid(m) - torch.sigmoid(m_ref)).abs().max()))
            st["dp_cal"] = max(st["dp_cal"],
                               float((torch.sigmoid(m / temperature) - torch.sigmoid(m_ref / temperature)).abs().max()))
            st["dmargin"] = max(st["dmargin"], float((m - m_ref).abs().max()))
        if (i + 1) % 200 == 0:
            print(f"  agreement: {i + 1}/{len(decisions)} decisions", flush=True)
    return stats


def latency(scorer, fns: dict, decisions: list[dict], repeats: int) -> dict:
    """name -> {N: (median ms per call, min)} at T = 64, the variants interleaved round by round."""
    import torch

    from reranker.scorer.data import pad_trajectories, resize_image
    from reranker.scorer.model import as_lengths
    from reranker.trajectory import as_batch

    size = tuple(scorer.image_size)
    out = {}
    for N in (64, 16):
        calls = []
        for d in decisions:
            img = resize_image(d["image"], size)
            ctx = scorer.context(img, d["instruction"])
            x, lengths = pad_trajectories(as_batch(d["candidates"][:N]))
            calls.append((ctx, x, as_lengths(lengths, x), img, d["instruction"]))
        times: dict[str, list[float]] = {k: [] for k in fns}
        with torch.inference_mode():
            for fn in fns.values():  # warm-up (exports, compiles, caches)
                for c in calls:
                    _call(fn, *c)
            for _ in range(repeats):
                for k, fn in fns.items():
                    for c in calls:
                        t0 = time.perf_counter()
                        _call(fn, *c)
                        times[k].append(time.perf_counter() - t0)
        for k, ts in times.items():
            out.setdefault(k, {})[N] = (1e3 * statistics.median(ts), 1e3 * min(ts))
    ctx_ms = []
    for d in decisions:
        img = resize_image(d["image"], size)
        t0 = time.perf_counter()
        scorer.context(img, d["instruction"])
        ctx_ms.append(1e3 * (time.perf_counter() - t0))
    out["context_ms"] = statistics.median(ctx_ms)
    return out


def flops_per_call(scorer, decision: dict) -> float:
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from reranker.scorer.data import pad_trajectories, resize_image
    from reranker.trajectory import as_batch

    ctx = scorer.context(resize_image(decision["image"], tuple(scorer.image_size)), decision["instruction"])
    x, lengths = pad_trajectories(as_batch(decision["candidates"][:64]))
    with torch.inference_mode(), FlopCounterMode(display=False) as fc:
        scorer.model.score_candidates(ctx, x, lengths)
    return float(fc.get_total_flops())


def notes(lat: dict, stats: dict, floor_ms: float) -> list[str]:
    """Which variant is kept and why, from this run's figures."""
    ok = [k for k, st in stats.items() if st["same"] / st["n"] >= 0.99 and st["dp_cal"] <= 0.01]
    branch = [k for k in ok if k != "onnx-decision"]  # the per-candidate branch alone (its time has no context)
    best = min(branch, key=lambda k: lat[k][64][0]) if branch else "reference"
    out = ["## Verdict", "",
           f"- Kept: **{best}** ({lat[best][64][0] / 64:.3f} ms per candidate at N = 64, "
           f"{lat['reference'][64][0] / lat[best][64][0]:.2f}x the reference), the fastest variant that keeps the "
           "decisions; it is the default (`PMAPScorer(backend='auto')`) when the `[onnx]` extra is installed.",
           "- `eager` is the reference's own graph with the attribute heads' category CNN run on the keyframe "
           "glimpse only (the logits read nothing else): the same numbers to the last bit in float32, a few % less "
           "work.",
           "- `onnx`: the same graph on ONNX Runtime, which fuses the element-wise operators (GELU, LayerNorm, "
           "GroupNorm, residual adds) into its GEMMs and convolutions and pays less per operator; agreement to ~1e-5.",
           ]
    if "onnx-decision" in stats:
        st, (d64, d16) = stats["onnx-decision"], (lat["onnx-decision"][64][0], lat["onnx-decision"][16][0])
        o64, o16 = lat["onnx"][64][0] + lat["context_ms"], lat["onnx"][16][0] + lat["context_ms"]
        out.append(f"- `onnx-decision` (the default's path: context and candidates in one ONNX Runtime run, which "
                   "holds no interpreter lock, so it runs beside the feasibility checker at full speed): "
                   f"{d64:.1f} / {d16:.1f} ms per call at N = 64 / 16 against {o64:.1f} / {o16:.1f} ms for `onnx` + "
                   f"the eager context; the same winner in {st['same']} of {st['n']} decisions, calibrated p within "
                   f"{st['dp_cal']:.1e} ({'meets' if 'onnx-decision' in ok else '**fails**'} the criterion).")
    for k in ("int8", "onnx-int8"):
        if k in stats and k not in ok:
            st = stats[k]
            out.append(f"- `{k}` (dynamic int8 weights of the linear layers) is rejected: the winner changes in "
                       f"{st['n'] - st['same']} of {st['n']} decisions and calibrated p moves by up to "
                       f"{st['dp_cal']:.2f}, which no speed would make up for ({_int8_units()}).")
    if "compile" in lat:
        out.append(f"- `compile` (`torch.compile`, inductor): {lat['compile'][64][0]:.1f} ms per call at N = 64.")
    else:
        out.append("- `torch.compile` (run with `--compile`): measured once on the d' = 256 scorer shipped "
                   "before (load ~3.9, 1 thread): 175 s to compile, then no gain over eager (100-119 ms vs 91-108 ms "
                   "per call at N = 64, interleaved): the time is in GEMMs and convolutions, which inductor hands to "
                   "the same MKL / oneDNN kernels. Rejected.")
    per_cand = lat[best][64][0] / 64
    if per_cand <= 0.2:
        out += [f"- The target (<= 0.2 ms per candidate at N = 64 on one thread) is met: {per_cand:.3f} ms.", ""]
    else:
        out += [f"- The target (<= 0.2 ms per candidate at N = 64 on one thread) is not met: {per_cand:.3f} ms, "
                f"{per_cand / floor_ms:.1f}x this model's arithmetic floor ({floor_ms:.3f} ms per candidate at the "
                "measured float32 GEMM rate)" + (": the floor itself is above the target, so it needs fewer FLOPs, a "
                "faster core or a GPU." if floor_ms > 0.2 else ": the floor is below it, so the gap is the cost per "
                "operator at these small shapes (8-channel S4 blocks, 128-wide layers, 24-pixel glimpse windows), "
                "not the arithmetic."), ""]
    return out


def checkpoint_main(args) -> int:
    import torch

    from reranker.reports import write_report
    from reranker.scorer.bench import matmul_rate
    from reranker.scorer.checkpoint import read_calibration
    from reranker.scorer.model import PMAPScorer

    torch.set_num_threads(1)
    load0 = os.getloadavg()
    scorer = PMAPScorer.from_checkpoint(args.checkpoint, backend="eager")
    temperature = args.temperature
    if temperature is None:
        cal = read_calibration(Path(args.checkpoint))
        temperature = 1.0 if cal is None else float(cal["temperature"])
    decisions = grounding_decisions(Path(args.grounding)) if args.grounding else []
    decisions += vla_decisions(args.vla_scenes, VLA_SEED)
    fns = variants(scorer, args.compile)
    print(f"{len(decisions)} decisions; variants {list(fns)}", flush=True)
    t0 = time.perf_counter()
    stats = agreement(scorer, fns, decisions, temperature)
    t_agree = time.perf_counter() - t0
    vla = [d for d in decisions if d["source"] == "vla"][: args.timing_scenes]
    rate = matmul_rate()
    lat = latency(scorer, fns, vla, args.repeats)
    flops = flops_per_call(scorer, vla[0])
    rate_end = matmul_rate()
    load1 = os.getloadavg()
    n_g = sum(d["source"] == "grounding" for d in decisions)
    lines = [
        "# PMAP scorer: fast paths on the real model (one thread)", "",
        f"Command: `{' '.join(['python', *sys.argv])}`  ",
        f"Checkpoint: `{args.checkpoint}`; calibration temperature used for p_cal: {temperature:.3f}.  ",
        f"Machine: {_machine()}; torch {torch.__version__} on 1 thread; load average (1, 5, 15 min) "
        f"{load0[0]:.2f}, {load0[1]:.2f}, {load0[2]:.2f} at the start and {load1[0]:.2f}, {load1[1]:.2f}, "
        f"{load1[2]:.2f} at the end.  ",
        f"Floor: the eager graph's {flops / 64 / 1e6:.1f} MFLOP per candidate (matmuls, convolutions and attention, "
        f"`torch.utils.flop_counter`) at the 1024^3 float32 GEMM rate measured in this run ({rate:.1f} GFLOP/s "
        f"before the timing, {rate_end:.1f} after): **{flops / 64 / max(rate, rate_end) * 1e-6:.3f} ms per "
        "candidate** at the better of the two rates.", "",
        f"## Latency at T = {T} (median over {args.repeats} rounds x {len(vla)} VLA decisions, variants interleaved)",
        "",
        "| variant | N = 64 per call [ms] (min) | N = 64 per candidate [ms] | N = 16 per call [ms] (min) | "
        "speed-up vs reference at N = 64 |",
        "|---|---:|---:|---:|---:|",
    ]
    ref64 = lat["reference"][64][0]
    for k in fns:
        (m64, n64), (m16, n16) = lat[k][64], lat[k][16]
        lines.append(f"| {k} | {m64:.1f} ({n64:.1f}) | {m64 / 64:.3f} | {m16:.1f} ({n16:.1f}) | {ref64 / m64:.2f}x |")
    lines += ["", f"Context (image CNN, text encoder, keys/values; once per decision): {lat['context_ms']:.1f} ms. "
              "`onnx-decision` is the whole decision in one ONNX Runtime run (`fast.OnnxDecisionGraph`, what "
              "`PMAPScorer.score` runs): its times include the context; compare it with `onnx` + the context.", "",
              f"## Agreement with the reference on {len(decisions)} recorded decisions "
              f"({n_g} grounding-benchmark scenes with their own 2-6 candidates, {len(decisions) - n_g} VLA-sampler "
              f"scenes with N = 64; {t_agree:.0f} s)", "",
              "| variant | same winner | max abs(p - p_ref) raw | max abs(p - p_ref) calibrated | max logit-margin "
              "change | meets the criterion |", "|---|---:|---:|---:|---:|---|"]
    for k, st in stats.items():
        ok = st["same"] / st["n"] >= 0.99 and st["dp_cal"] <= 0.01
        lines.append(f"| {k} | {st['same']}/{st['n']} ({100 * st['same'] / st['n']:.1f}%) | {st['dp']:.2e} | "
                     f"{st['dp_cal']:.2e} | {st['dmargin']:.2e} | {'yes' if ok else '**no**'} |")
    lines += ["", "Criterion (issue 18): the same winner on >= 99% of the decisions and calibrated p within 0.01.", ""]
    lines += notes(lat, stats, flops / 64 / max(rate, rate_end) * 1e-6)
    text = "\n".join(lines) + "\n"
    print(text)
    print(f"wrote {write_report(args.report, text)}")
    return 0


def main() -> int:
    if "--checkpoint" not in sys.argv:
        from reranker.cli import main as cli

        return cli(["scorer-bench", *sys.argv[1:]])
    from reranker.reports import default_report

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True, help="scorer checkpoint folder")
    ap.add_argument("--grounding", default="data/grounding", help="grounding benchmark cache folder ('' for none)")
    ap.add_argument("--vla-scenes", type=int, default=400, help="VLA-sampler decisions (N = 64, T = 64)")
    ap.add_argument("--timing-scenes", type=int, default=3, help="VLA decisions timed per round")
    ap.add_argument("--repeats", type=int, default=15, help="timing rounds")
    ap.add_argument("--temperature", type=float, default=None, help="calibration temperature for p_cal")
    ap.add_argument("--compile", action="store_true", help="also time torch.compile (minutes of compilation)")
    ap.add_argument("--report", type=Path, default=default_report("scorer_fast"), help="Markdown report")
    return checkpoint_main(ap.parse_args())


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.exit(main())
