"""Reduced-precision variants of the exported policy, beside fp32 (``ldvrl-bench bench quantize``).

Variants (each an ONNX file made from the fp32 export, with ONNX Runtime's own tools unless noted):

* ``int8-blockwise-fc``: weight-only int8 with one scale per block of 128 weights, on the big fully
  connected layer only (4992 x 512: 10.2 of the 11.1 MB), as ORT's ``MatMulNBits`` (8 bits,
  ``accuracy_level=4``: activations quantised per block on the fly, int8 dot products). At batch 1
  that layer is a matrix-vector product bound by reading its weights, so a quarter of the bytes is
  most of the win, and per-block scales keep the Q-values close (the per-tensor activation scale of
  the static/dynamic variants is what flips actions). Written by :func:`ldvrl_bench.models.int8.blockwise_int8`
  (ORT's own ``MatMulNBitsQuantizer`` needs ``onnx_ir``, not a dependency);
* ``int8-static-qdq``: static int8, QDQ format (QuantizeLinear/DequantizeLinear pairs that ORT fuses
  into int8 kernels), per-channel weights, activations calibrated (MinMax) on recorded states;
* ``int8-static-qop``: the same calibration in the QOperator format (QLinearConv, QGemm);
  both static variants quantise the weight-holding ops only (:data:`STATIC_OPS`);
* ``int8-dynamic``: dynamic int8 everywhere (weights int8, activation scales computed per call;
  convolutions become ConvInteger);
* ``int8-dynamic-fc``: dynamic int8 on the fully connected layers only (MatMul/Gemm): they hold 98% of
  the weights, and at batch 1 they are bound by reading those weights;
* ``fp16``: weights and compute in float16, inputs and outputs kept float32;
* ``bf16``: probed: ORT's CPU provider is asked for a bfloat16 MatMul; when it has none (1.32 has
  none on x86, even on this AVX-512-BF16/AMX CPU) the row records that measured reason.

Each is timed on one decision (single stream, the same harness as everything else, variants taking
turns in rounds) and compared with fp32 on **held-out** recorded states: states from episodes that
were not used for calibration. fp32 stays the default unless a variant is both faster and agrees on
>= 99% of the actions (:data:`AGREEMENT_TARGET`).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ldvrl_bench.models.export import action_agreement, ort_q_values, ort_session, recorded_states
from ldvrl_bench.models.int8 import BLOCKWISE_MIN_K, blockwise_int8
from ldvrl_runtime.policy import FRAMES_INPUT
from ldvrl_runtime.timing import TimingResult, time_callable

VARIANTS = ("fp32", "int8-blockwise-fc", "int8-static-qdq", "int8-static-qop", "int8-dynamic", "int8-dynamic-fc",
            "fp16", "bf16")
#: The ops the static variants quantise: the ones that hold the weights. ORT's default list also takes the
#: ensemble's vote (Less, Where, Concat of the members' Q-values): the calibrator then logs a 9-line protobuf
#: dump of the boolean ``/Less_output_0`` it cannot quantise, and the QOperator format fails to load ("Invalid
#: model with unknown initializers/tensors {'/Concat_output_0'}").
STATIC_OPS = ("Conv", "MatMul", "Gemm")
#: Action agreement with fp32 a variant needs to be recommended.
AGREEMENT_TARGET = 0.99
#: Seeds of the calibration and held-out episodes (disjoint episode sets: ``seed * 1000 + k``).
CALIB_SEED, TEST_SEED = 1, 2


def _copy_metadata(src: Path, dst: Path) -> None:
    import onnx

    meta = {p.key: p.value for p in onnx.load(str(src), load_external_data=False).metadata_props}
    m = onnx.load(str(dst))
    del m.metadata_props[:]
    for k, v in meta.items():
        m.metadata_props.add(key=k, value=v)
    onnx.save(m, str(dst))


class _Reader:
    """Calibration batches for ORT's static quantiser (one state per call, as served)."""

    def __init__(self, frames_name: str, frames: np.ndarray, bbox: np.ndarray) -> None:
        self._it = iter(range(len(frames)))
        self._name, self._frames, self._bbox = frames_name, frames, bbox

    def get_next(self) -> dict[str, np.ndarray] | None:
        i = next(self._it, None)
        if i is None:
            return None
        return {self._name: self._frames[i:i + 1], "bounding_box": self._bbox[i:i + 1]}

    def rewind(self) -> None:
        self._it = iter(range(len(self._frames)))


def bf16_probe() -> str | None:
    """None when ORT's CPU provider runs a bfloat16 MatMul, else its error (the measured reason)."""
    import onnx.helper as h
    import onnxruntime as ort
    from onnx import TensorProto

    bf = TensorProto.BFLOAT16
    g = h.make_graph([h.make_node("MatMul", ["a", "b"], ["c"])], "bf16-probe",
                     [h.make_tensor_value_info("a", bf, [4, 4]), h.make_tensor_value_info("b", bf, [4, 4])],
                     [h.make_tensor_value_info("c", bf, [4, 4])])
    model = h.make_model(g, opset_imports=[h.make_opsetid("", 17)])
    try:
        ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    except Exception as e:  # ORT's own exception types
        return str(e).strip().splitlines()[-1]
    return None


def make_variant(name: str, fp32: Path, out: Path, calib: tuple[np.ndarray, np.ndarray], frames_name: str) -> Path:
    """Write variant ``name`` of the fp32 model ``fp32`` to ``out``.

    Raises:
        ValueError: unknown variant name.
        RuntimeError: the variant cannot run here (the message is the measured reason).
    """
    import onnx
    from onnxruntime.quantization import QuantFormat, QuantType, quant_pre_process, quantize_dynamic, quantize_static

    if name not in VARIANTS:
        raise ValueError(f"unknown variant {name!r}; valid: {', '.join(VARIANTS)}")
    if name == "fp32":
        out.write_bytes(fp32.read_bytes())
        return out
    if name == "int8-blockwise-fc":
        if blockwise_int8(fp32, out) == 0:
            raise RuntimeError(f"no fully connected layer with K >= {BLOCKWISE_MIN_K} to convert in {fp32}")
        return out
    if name == "bf16":
        reason = bf16_probe()
        raise RuntimeError(f"no bfloat16 kernels in ONNX Runtime's CPU provider here: {reason}" if reason else
                           "ORT runs bf16 MatMul here, but no bf16 converter is wired in")
    with tempfile.TemporaryDirectory(prefix="ldvrl-quant-") as tmp:
        pre = Path(tmp) / "pre.onnx"
        quant_pre_process(str(fp32), str(pre))  # shape inference + graph optimisation, as ORT recommends
        if name.startswith("int8-static"):
            fmt = QuantFormat.QDQ if name.endswith("qdq") else QuantFormat.QOperator
            quantize_static(str(pre), str(out), _Reader(frames_name, *calib), quant_format=fmt, per_channel=True,
                            activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                            op_types_to_quantize=list(STATIC_OPS))
        elif name == "int8-dynamic":
            quantize_dynamic(str(pre), str(out), weight_type=QuantType.QInt8)
        elif name == "int8-dynamic-fc":
            quantize_dynamic(str(pre), str(out), weight_type=QuantType.QInt8, op_types_to_quantize=["MatMul", "Gemm"])
        elif name == "fp16":
            from onnxruntime.transformers.float16 import convert_float_to_float16

            onnx.save(convert_float_to_float16(onnx.load(str(fp32)), keep_io_types=True), str(out))
    _copy_metadata(fp32, out)
    return out


def run_quantize(model: str | os.PathLike[str], run: str | os.PathLike[str], *, calib_states: int = 300,
                 test_states: int = 300, threads: int = 1, min_time_s: float = 2.0, rounds: int = 4,
                 variants: tuple[str, ...] = VARIANTS, out_dir: str | os.PathLike[str] | None = None,
                 states: dict[str, tuple[np.ndarray, np.ndarray]] | None = None) -> dict[str, Any]:
    """Make, time and check every variant of ``model``.

    Args:
        model: the fp32 exported policy.
        run: its source model (flies the env to record the calibration and held-out states).
        calib_states: calibration states (episodes of seed :data:`CALIB_SEED`).
        test_states: held-out states (episodes of seed :data:`TEST_SEED`).
        threads: ORT intra-op threads.
        min_time_s: timed seconds per variant (over all rounds).
        rounds: alternating timing rounds.
        variants: which variants.
        out_dir: keep the variants' .onnx files here (default: a temporary directory).
        states: ``{"calib": (frames, bbox), "test": (frames, bbox)}`` instead of recording them (tests).

    Returns:
        ``{"variants": [{name, p50_ms, p99_ms, latency_vs_fp32, agreement, max_abs_dq, bytes, error}],
        "recommended": name, "reason": ..., ...}``.
    """
    src = Path(model)
    if not src.is_file():
        raise ValueError(f"--model {src} does not exist (export one with `ldvrl-bench export`)")
    if "fp32" not in variants:
        variants = ("fp32", *variants)
    if states is None:
        states = {"calib": recorded_states(run, calib_states, seed=CALIB_SEED),
                  "test": recorded_states(run, test_states, seed=TEST_SEED)}
    test_f, test_b = states["test"]
    tmp = tempfile.TemporaryDirectory(prefix="ldvrl-quant-out-")
    dst = Path(out_dir) if out_dir is not None else Path(tmp.name)
    dst.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    sessions: list[Any] = []
    try:
        frames_name = next(i.name for i in ort_session(src).get_inputs() if i.name in FRAMES_INPUT.values())
        q_ref: np.ndarray | None = None
        for name in variants:
            row: dict[str, Any] = {"name": name, "error": None}
            try:
                path = make_variant(name, src, dst / f"{src.stem}-{name}.onnx", states["calib"], frames_name)
                sess = ort_session(path, threads)
                q = ort_q_values(sess, test_f, test_b, batch=1)
                if q_ref is None:
                    q_ref = q
                agree = action_agreement(q_ref, q)
                row.update({"path": str(path), "bytes": path.stat().st_size, "agreement": agree["argmax_agreement"],
                            "disagreements": agree["argmax_disagreements"], "n_test_states": agree["n_states"],
                            "max_abs_dq": float(np.max(np.abs(q - q_ref)))})
            except Exception as e:  # a variant that cannot be made or run here is recorded, the rest go on
                row["error"] = f"{type(e).__name__}: {str(e).strip().splitlines()[-1] if str(e).strip() else ''}"
                sess = None
            rows.append(row)
            sessions.append(sess)
        samples: list[list[float]] = [[] for _ in rows]
        n = len(test_f)
        for _ in range(rounds):
            for k, sess in enumerate(sessions):
                if sess is None:
                    continue
                it = iter(range(10 ** 9))

                def one(s: Any = sess, nxt: Any = it) -> None:
                    i = next(nxt) % n
                    s.run(["q_values"], {frames_name: test_f[i:i + 1], "bounding_box": test_b[i:i + 1]})

                samples[k] += time_callable(one, warmup=20, min_runs=50, min_time_s=min_time_s / rounds).samples_ms
    finally:
        tmp.cleanup() if out_dir is None else None
    fp32_p50 = None
    for row, smp in zip(rows, samples, strict=True):
        if smp:
            t = TimingResult(samples_ms=smp)
            row.update({"n": t.n, "p50_ms": t.p50_ms, "p90_ms": t.p90_ms, "p99_ms": t.p99_ms, "mean_ms": t.mean_ms})
            if row["name"] == "fp32":
                fp32_p50 = t.p50_ms
    for row in rows:
        if row.get("p50_ms") is not None and fp32_p50:
            row["latency_vs_fp32"] = row["p50_ms"] / fp32_p50
    winners = [r for r in rows if r["name"] != "fp32" and r.get("latency_vs_fp32") is not None
               and r["latency_vs_fp32"] < 1.0 and r["agreement"] >= AGREEMENT_TARGET]
    if winners:
        best = min(winners, key=lambda r: r["latency_vs_fp32"])
        rec, reason = best["name"], (f"{best['latency_vs_fp32']:.2f}x fp32 latency with "
                                     f"{100 * best['agreement']:.2f}% action agreement on held-out states")
    else:
        rec, reason = "fp32", f"no variant is both faster and >= {100 * AGREEMENT_TARGET:.0f}% in agreement"
    return {"variants": rows, "recommended": rec, "reason": reason, "threads": threads,
            "n_calib_states": len(states["calib"][0]), "n_test_states": len(test_f),
            "states": f"calibration: episodes of seed {CALIB_SEED}; held-out: episodes of seed {TEST_SEED} "
                      "(the model and the servo flying its env)",
            "agreement_target": AGREEMENT_TARGET}
