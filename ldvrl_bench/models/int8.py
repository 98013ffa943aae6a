"""Weight-only blockwise int8 for the exported Q-network: the big fully connected layers as ONNX Runtime's
``MatMulNBits`` (``ldvrl-bench export --precision int8-blockwise-fc``; timed against fp32 by
``ldvrl-bench bench quantize``, docs/deployment.md).

At batch 1 a fully connected layer is a matrix-vector product bound by reading its weights, so a quarter
of the bytes is most of the win, and one scale per block of 128 weights keeps the Q-values close.
ORT's own ``MatMulNBitsQuantizer`` needs ``onnx_ir``, not a dependency, hence this rewrite.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: Block size (along K) of the blockwise int8 weights, and the smallest K a layer needs to be converted.
BLOCK_SIZE, BLOCKWISE_MIN_K = 128, 4096

def blockwise_int8(src: Path, dst: Path, *, block_size: int = BLOCK_SIZE, min_k: int = BLOCKWISE_MIN_K,
                   accuracy_level: int = 4) -> int:
    """Rewrite each ``Gemm`` (constant weights, ``transB=1``, alpha = beta = 1) with ``K >= min_k`` inputs as
    ORT's ``MatMulNBits`` (8-bit symmetric weights, one fp32 scale per ``block_size`` weights of a row)
    plus the bias ``Add``. Returns how many layers were converted.

    The packed layout: ``B`` uint8 (N, ceil(K / block_size), block_size) holding ``round(w / scale) + 128``
    (the op's default zero point for 8 bits), ``scales`` float32 (N * blocks,), K zero-padded to whole blocks.
    A weight read by several Gemms (a mirrored ensemble runs each network twice) is packed once and shared:
    one initializer per name, as ONNX requires, and no second copy of its bytes.
    """
    import onnx
    from onnx import helper, numpy_helper

    model = onnx.load(str(src))
    g = model.graph
    inits = {i.name: i for i in g.initializer}
    nodes, converted = [], 0
    packed: set[str] = set()  # weights already converted, by name
    for n in g.node:
        attrs = {a.name: helper.get_attribute_value(a) for a in n.attribute}
        if not (n.op_type == "Gemm" and n.input[1] in inits and len(n.input) == 3 and attrs.get("transB", 0) == 1
                and attrs.get("transA", 0) == 0 and attrs.get("alpha", 1.0) == 1.0 and attrs.get("beta", 1.0) == 1.0):
            nodes.append(n)
            continue
        n_out, k = (int(d) for d in inits[n.input[1]].dims)  # (N, K)
        if k < min_k:
            nodes.append(n)
            continue
        qname, sname, mm = f"{n.input[1]}.int8_blocks", f"{n.input[1]}.block_scales", f"{n.output[0]}.matmul"
        if n.input[1] not in packed:
            w = numpy_helper.to_array(inits[n.input[1]]).astype(np.float32)
            blocks = -(-k // block_size)
            padded = np.zeros((n_out, blocks * block_size), np.float32)
            padded[:, :k] = w
            wb = padded.reshape(n_out, blocks, block_size)
            scale = np.abs(wb).max(axis=-1) / 127.0
            scale[scale == 0] = 1.0
            codes = (np.clip(np.rint(wb / scale[..., None]), -127, 127) + 128).astype(np.uint8)
            g.initializer.extend([numpy_helper.from_array(codes, qname),
                                  numpy_helper.from_array(scale.reshape(-1).astype(np.float32), sname)])
            packed.add(n.input[1])
        nodes.append(helper.make_node("MatMulNBits", [n.input[0], qname, sname], [mm], domain="com.microsoft",
                                      K=k, N=n_out, bits=8, block_size=block_size, accuracy_level=accuracy_level))
        nodes.append(helper.make_node("Add", [mm, n.input[2]], [n.output[0]]))
        converted += 1
    del g.node[:]
    g.node.extend(nodes)
    if converted and not any(o.domain == "com.microsoft" for o in model.opset_import):
        model.opset_import.append(helper.make_opsetid("com.microsoft", 1))
    # drop the fp32 weights that no node reads any more
    used = {i for nd in g.node for i in nd.input}
    keep = [i for i in g.initializer if i.name in used]
    del g.initializer[:]
    g.initializer.extend(keep)
    onnx.save(model, str(dst))
    return converted
