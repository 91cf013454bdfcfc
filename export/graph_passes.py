"""Exact rewrites of an exported ONNX graph into the ops ONNX Runtime runs fastest.

``einsum_to_matmul``: the detector's attention is written with ``torch.einsum``, which the
dynamo exporter keeps as ONNX ``Einsum``; ONNX Runtime's CPU Einsum kernel ran 3x slower
than the same contraction as Transpose + MatMul (bench/graph_speed.py profiles both). Every
two-operand Einsum whose letters are batch, contracted or free (no letter repeated within an
operand, none summed away inside one operand, no ellipsis) and whose input shapes are known
becomes: each operand transposed to (batch, free, contracted) and reshaped to one batched
matrix, one MatMul, reshaped and transposed to the equation's output order. The product is the
same sum of the same terms; only float32 rounding of the summation order may differ.

Not done, on purpose: fusing the gap test's ``ReduceSum(Mul(x, x))`` into ``ReduceSumSquare``
(0.6 ms at n_R 16) sums the same squares in another order, and that flips the test's ArgMin
in a noise-only range bin whose two best slots tie to float32 rounding
(tests/export/test_frontend_graph.py's frames have one), moving the map there by the noise level.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import onnx
from onnx import helper, numpy_helper


@dataclass(frozen=True)
class _Plan:
    """How one Einsum becomes Transpose/Reshape/MatMul: letter groups and their sizes."""

    a: str
    b: str
    out: str
    batch: str
    contracted: str
    free_a: str
    free_b: str
    size: dict[str, int]


def _plan(equation: str, shape_a: list[int], shape_b: list[int]) -> _Plan | None:
    """The plan for ``equation`` on static shapes, or None where it is not a batched matmul."""
    eq = equation.replace(" ", "")
    if "..." in eq or "->" not in eq:
        return None
    ins, out = eq.split("->")
    parts = ins.split(",")
    if len(parts) != 2:
        return None
    a, b = parts
    if any(len(set(s)) != len(s) for s in (a, b, out)) or len(a) != len(shape_a):
        return None
    if len(b) != len(shape_b) or any(d <= 0 for d in (*shape_a, *shape_b)):
        return None
    if any(c not in out for c in (set(a) ^ set(b))) or any(c not in a + b for c in out):
        return None  # a letter summed inside one operand: not a plain matmul
    size: dict[str, int] = {}
    for letters, shape in ((a, shape_a), (b, shape_b)):
        for c, d in zip(letters, shape, strict=True):
            if size.setdefault(c, d) != d:
                return None  # broadcasting: leave it to Einsum
    batch = "".join(c for c in out if c in a and c in b)
    return _Plan(
        a=a,
        b=b,
        out=out,
        batch=batch,
        contracted="".join(c for c in a if c in b and c not in out),
        free_a="".join(c for c in a if c not in b),
        free_b="".join(c for c in b if c not in a),
        size=size,
    )


class _Builder:
    """New nodes and shape initializers for one rewritten Einsum, named after it."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.nodes: list[onnx.NodeProto] = []
        self.inits: list[onnx.TensorProto] = []

    def name(self, what: str) -> str:
        return f"{self.prefix}/{what}"

    def transpose(self, x: str, src: str, dst: str, what: str) -> str:
        if src == dst:
            return x
        perm = [src.index(c) for c in dst]
        out = self.name(what)
        self.nodes.append(helper.make_node("Transpose", [x], [out], name=out, perm=perm))
        return out

    def reshape(self, x: str, shape: list[int], what: str, out: str | None = None) -> str:
        const = numpy_helper.from_array(np.array(shape, dtype=np.int64), self.name(what + "_shape"))
        self.inits.append(const)
        out = out or self.name(what)
        self.nodes.append(helper.make_node("Reshape", [x, const.name], [out], name=self.name(what)))
        return out


def _lower(node: onnx.NodeProto, plan: _Plan) -> _Builder:
    """Transpose + Reshape + MatMul + Reshape + Transpose computing ``node``'s Einsum."""
    bld = _Builder(node.name or f"einsum_{node.output[0]}")
    size = plan.size
    dims = [size[c] for c in plan.batch]

    def prod(letters: str) -> int:
        return math.prod(size[c] for c in letters)

    order_a = plan.batch + plan.free_a + plan.contracted
    order_b = plan.batch + plan.contracted + plan.free_b
    a = bld.transpose(node.input[0], plan.a, order_a, "a_t")
    b = bld.transpose(node.input[1], plan.b, order_b, "b_t")
    a = bld.reshape(a, [*dims, prod(plan.free_a), prod(plan.contracted)], "a_mat")
    b = bld.reshape(b, [*dims, prod(plan.contracted), prod(plan.free_b)], "b_mat")
    y = bld.name("matmul")
    bld.nodes.append(helper.make_node("MatMul", [a, b], [y], name=y))
    order_y = plan.batch + plan.free_a + plan.free_b
    if order_y == plan.out:
        bld.reshape(y, [size[c] for c in order_y], "y", out=node.output[0])
    else:
        y = bld.reshape(y, [size[c] for c in order_y], "y")
        perm = [order_y.index(c) for c in plan.out]
        bld.nodes.append(
            helper.make_node("Transpose", [y], [node.output[0]], name=bld.name("y_t"), perm=perm)
        )
    return bld


def _static_shapes(model: onnx.ModelProto) -> dict[str, list[int]]:
    inferred = onnx.shape_inference.infer_shapes(model)
    g = inferred.graph
    out: dict[str, list[int]] = {}
    for v in (*g.input, *g.value_info, *g.output):
        dims = v.type.tensor_type.shape.dim
        if all(d.HasField("dim_value") for d in dims):
            out[v.name] = [d.dim_value for d in dims]
    for init in g.initializer:
        out[init.name] = list(init.dims)
    return out


def einsum_to_matmul(model: onnx.ModelProto) -> tuple[onnx.ModelProto, int]:
    """``model`` with every plain two-operand Einsum lowered to MatMul; and how many were.

    Einsums this cannot lower exactly (see the module docstring) stay as they are.
    """
    shapes = _static_shapes(model)
    out = onnx.ModelProto()
    out.CopyFrom(model)
    nodes: list[onnx.NodeProto] = []
    done = 0
    for node in out.graph.node:
        plan = None
        if node.op_type == "Einsum" and node.domain in ("", "ai.onnx") and len(node.input) == 2:
            eq = next((a.s.decode() for a in node.attribute if a.name == "equation"), "")
            sa, sb = shapes.get(node.input[0]), shapes.get(node.input[1])
            plan = None if sa is None or sb is None else _plan(eq, sa, sb)
        if plan is None:
            nodes.append(node)
            continue
        bld = _lower(node, plan)
        nodes.extend(bld.nodes)
        out.graph.initializer.extend(bld.inits)
        done += 1
    del out.graph.node[:]
    out.graph.node.extend(nodes)
    return out, done


def optimise(model: onnx.ModelProto) -> tuple[onnx.ModelProto, dict[str, int]]:
    """Every rewrite of this module, in order; how many nodes each rewrote."""
    model, n_einsum = einsum_to_matmul(model)
    return model, {"einsum_to_matmul": n_einsum}
