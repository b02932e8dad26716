"""The ONNX graph of EfficientNet-Lite0: a valid model, and refused for networks it does not describe."""

from __future__ import annotations

import onnx
import pytest
from efficientnet_lite_pytorch import EfficientNet

from affordgrasp.errors import AffordGraspError
from affordgrasp.perception._lite0_graph import FEATURES_NAME, INPUT_NAME, PROBS_NAME, lite0_onnx


def test_the_graph_is_a_valid_model_of_convolutions_clips_and_skips() -> None:
    model = onnx.load_from_string(lite0_onnx(EfficientNet.from_name("efficientnet-lite0").eval()))
    onnx.checker.check_model(model, full_check=True)
    assert [i.name for i in model.graph.input] == [INPUT_NAME]
    assert [o.name for o in model.graph.output] == [FEATURES_NAME, PROBS_NAME]
    ops = [node.op_type for node in model.graph.node]
    # Stem, 16 blocks (the first without expansion), head: 49 convolutions, each but the 16
    # projections followed by a clip; 9 blocks repeat a stage and add their input.
    assert ops.count("Conv") == 49 and ops.count("Clip") == 33 and ops.count("Add") == 9
    assert "BatchNormalization" not in ops and "Pad" not in ops
    dims = [d.dim_value or d.dim_param for d in model.graph.input[0].type.tensor_type.shape.dim]
    assert dims == ["n", 3, 224, 224]


def test_a_network_with_squeeze_and_excitation_is_refused() -> None:
    with pytest.raises(AffordGraspError, match="expected EfficientNet-Lite"):
        lite0_onnx(EfficientNet.from_name("efficientnet-b0").eval())
