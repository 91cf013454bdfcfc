"""The exact ONNX rewrites of export.graph_passes: the same answers, the ops ORT runs fastest."""

from __future__ import annotations

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper

from deeperradar.export.graph_passes import einsum_to_matmul, optimise


def _model(
    nodes: list[onnx.NodeProto], shapes: dict[str, list[int]], out_shape: list[int]
) -> onnx.ModelProto:
    inputs = [helper.make_tensor_value_info(n, TensorProto.FLOAT, s) for n, s in shapes.items()]
    out = helper.make_tensor_value_info("out", TensorProto.FLOAT, out_shape)
    graph = helper.make_graph(nodes, "g", inputs, [out])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 9
    return model


def _run(model: onnx.ModelProto, feeds: dict[str, np.ndarray]) -> np.ndarray:
    onnx.checker.check_model(model, full_check=True)
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    out: np.ndarray = sess.run(None, feeds)[0]
    return out


@pytest.mark.parametrize(
    ("equation", "shape_a", "shape_b"),
    [
        ("banc,bknc->bnak", [1, 4, 6, 3], [1, 5, 6, 3]),  # the radar attention's logits
        ("bnak,bknc->banc", [1, 6, 4, 5], [1, 5, 6, 3]),  # ... and its weighted sum
        ("banc,bahc->banh", [2, 4, 6, 3], [2, 4, 7, 3]),  # the camera attention's
        ("banj,banjc->banc", [1, 3, 4, 5], [1, 3, 4, 5, 2]),  # the LiDAR attention's
        ("ij,jk->ik", [3, 4], [4, 2]),
    ],
)
def test_einsum_becomes_matmul_with_the_same_answer(
    equation: str, shape_a: list[int], shape_b: list[int]
) -> None:
    rng = np.random.default_rng(0)
    feeds = {"a": rng.standard_normal(shape_a, dtype=np.float32)}
    feeds["b"] = rng.standard_normal(shape_b, dtype=np.float32)
    want = np.einsum(equation, feeds["a"].astype(np.float64), feeds["b"].astype(np.float64))
    model = _model(
        [helper.make_node("Einsum", ["a", "b"], ["out"], equation=equation)],
        {"a": shape_a, "b": shape_b},
        list(want.shape),
    )
    lowered, n = einsum_to_matmul(model)
    assert n == 1
    assert "Einsum" not in {node.op_type for node in lowered.graph.node}
    got = _run(lowered, feeds)
    assert got.shape == want.shape
    # float32 round-off of a sum of K products, in any order: K * eps * sum_i |a_i b_i|
    ins, out = equation.split("->")
    a, b = ins.split(",")
    k = int(np.prod([shape_a[a.index(c)] for c in a if c in b and c not in out]))
    magnitude = np.einsum(equation, np.abs(feeds["a"]), np.abs(feeds["b"])).astype(np.float64)
    bound = k * np.finfo(np.float32).eps * magnitude
    assert np.all(np.abs(got - want) <= bound)


@pytest.mark.parametrize(
    ("equation", "shape_a", "shape_b"),
    [
        ("ij,jk->i", [3, 4], [4, 2]),  # k summed inside one operand
        ("ii,ij->ij", [3, 3], [3, 2]),  # a repeated letter (a diagonal)
        ("...j,jk->...k", [2, 3, 4], [4, 2]),  # an ellipsis
    ],
)
def test_einsums_that_are_not_a_plain_matmul_stay(
    equation: str, shape_a: list[int], shape_b: list[int]
) -> None:
    model = _model(
        [helper.make_node("Einsum", ["a", "b"], ["out"], equation=equation)],
        {"a": shape_a, "b": shape_b},
        [],
    )
    lowered, n = einsum_to_matmul(model)
    assert n == 0 and [node.op_type for node in lowered.graph.node] == ["Einsum"]


def test_optimise_reports_each_rewrite() -> None:
    model = _model(
        [helper.make_node("Einsum", ["a", "b"], ["out"], equation="ij,jk->ik")],
        {"a": [2, 3], "b": [3, 4]},
        [2, 4],
    )
    _, counts = optimise(model)
    assert counts == {"einsum_to_matmul": 1}
