"""EfficientNet-Lite0 as an ONNX graph, built from the PyTorch model of ``efficientnet-lite-pytorch``.

ONNX Runtime runs the network's convolutions about a third faster than PyTorch's eager mode on
one CPU core, with the same outputs to float32 rounding. The graph is written node by node from the loaded model, walking it in the order of its
``extract_features`` and ``forward``: stem, mobile inverted bottleneck blocks (with their skip
connection where a block keeps its stride and width), head, global average pool, classifier.
Each batch norm is folded into the convolution before it, and each TensorFlow-style 'same'
padding becomes the convolution's own (possibly asymmetric) ``pads``, so the graph holds only
convolutions, ReLU6 clips, skip additions, the pool and the classifier. Nothing is exported or
traced: building it takes a fraction of a second.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import AffordGraspError

__all__ = ["lite0_onnx"]

# Opset 17 with IR version 8 loads in every ONNX Runtime release since 1.14.
_OPSET, _IR_VERSION = 17, 8
INPUT_NAME, FEATURES_NAME, PROBS_NAME = "images", "features", "probs"


class _Graph:
    """Nodes and weights of the graph being written; every value gets a fresh name."""

    def __init__(self) -> None:
        self.nodes: list[Any] = []
        self.initializers: list[Any] = []
        self._count = 0

    def name(self, stem: str) -> str:
        self._count += 1
        return f"{stem}_{self._count}"

    def constant(self, array: NDArray[Any], stem: str) -> str:
        from onnx import numpy_helper

        name = self.name(stem)
        self.initializers.append(numpy_helper.from_array(np.ascontiguousarray(array), name))
        return name

    def node(self, op: str, inputs: list[str], **attributes: Any) -> str:
        from onnx import helper

        output = self.name(op.lower())
        self.nodes.append(helper.make_node(op, inputs, [output], **attributes))
        return output

    def conv_norm(self, x: str, conv: Any, norm: Any) -> str:
        """``norm(conv(x))`` as one convolution: with ``s = gamma / sqrt(var + eps)`` the weights
        become ``s W`` and the bias ``s (b - mean) + beta``."""
        weight = conv.weight.detach().numpy().astype(np.float64)
        bias = np.zeros(weight.shape[0]) if conv.bias is None else conv.bias.detach().numpy().astype(np.float64)
        factor = norm.weight.detach().numpy() / np.sqrt(norm.running_var.detach().numpy() + norm.eps)
        weight = weight * factor[:, None, None, None]
        bias = (bias - norm.running_mean.detach().numpy()) * factor + norm.bias.detach().numpy()
        # The library pads with a separate layer (left, right, top, bottom) before the convolution.
        left = right = top = bottom = 0
        static = getattr(conv, "static_padding", None)
        if static is not None and hasattr(static, "padding"):
            left, right, top, bottom = static.padding
        pad_h, pad_w = conv.padding
        return self.node(
            "Conv", [x, self.constant(weight.astype(np.float32), "w"), self.constant(bias.astype(np.float32), "b")],
            kernel_shape=list(conv.kernel_size), strides=list(conv.stride), group=conv.groups,
            pads=[top + pad_h, left + pad_w, bottom + pad_h, right + pad_w],
        )

    def relu6(self, x: str) -> str:
        return self.node("Clip", [x, self.constant(np.float32(0.0), "zero"), self.constant(np.float32(6.0), "six")])


def lite0_onnx(model: Any) -> bytes:
    """The serialized ONNX model of an inference-mode ``efficientnet_lite_pytorch.EfficientNet``.

    Input ``images``: (n, 3, s, s) float32 with ``s`` the model's image size (224), as
    :func:`~affordgrasp.perception.backbone.imagenet_input` makes it. Outputs
    ``features``: (n, 1280) float32, the global average of the head's channels; ``probs``:
    (n, 1000) float32, the softmax of the classifier applied to them.

    Raises
    ------
    AffordGraspError
        The model uses a part this graph does not write (squeeze-and-excitation, an activation
        other than ReLU6, local pooling), as a version of the library other than EfficientNet-Lite
        might.
    """
    from onnx import TensorProto, helper

    params = model._global_params
    if params.relu_fn != "relu6" or params.local_pooling or any(block.has_se for block in model._blocks):
        raise AffordGraspError("expected EfficientNet-Lite (ReLU6, no squeeze-and-excitation, global pooling), "
                               f"got relu_fn={params.relu_fn!r}, local_pooling={params.local_pooling!r}")
    graph = _Graph()
    x = graph.relu6(graph.conv_norm(INPUT_NAME, model._conv_stem, model._bn0))
    for block in model._blocks:
        args = block._block_args
        inputs = x
        if args.expand_ratio != 1:
            x = graph.relu6(graph.conv_norm(x, block._expand_conv, block._bn0))
        x = graph.relu6(graph.conv_norm(x, block._depthwise_conv, block._bn1))
        x = graph.conv_norm(x, block._project_conv, block._bn2)
        # The library's test: a stage's first block keeps its stride as a list, which never
        # equals 1, so only the repeats after it add their input.
        if block.id_skip and args.stride == 1 and args.input_filters == args.output_filters:
            x = graph.node("Add", [x, inputs])
    x = graph.relu6(graph.conv_norm(x, model._conv_head, model._bn1))
    pooled = graph.node("Flatten", [graph.node("GlobalAveragePool", [x])], axis=1)
    graph.nodes.append(helper.make_node("Identity", [pooled], [FEATURES_NAME]))
    fc_weight = graph.constant(model._fc.weight.detach().numpy().astype(np.float32), "fc_w")
    fc_bias = graph.constant(model._fc.bias.detach().numpy().astype(np.float32), "fc_b")
    logits = graph.node("Gemm", [pooled, fc_weight, fc_bias], transB=1)
    graph.nodes.append(helper.make_node("Softmax", [logits], [PROBS_NAME], axis=1))
    n_features, n_classes = model._fc.in_features, model._fc.out_features
    size = params.image_size  # the static paddings were computed for it
    onnx_graph = helper.make_graph(
        graph.nodes, "efficientnet_lite0",
        [helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, ["n", 3, size, size])],
        [helper.make_tensor_value_info(FEATURES_NAME, TensorProto.FLOAT, ["n", n_features]),
         helper.make_tensor_value_info(PROBS_NAME, TensorProto.FLOAT, ["n", n_classes])],
        graph.initializers,
    )
    onnx_model = helper.make_model(onnx_graph, opset_imports=[helper.make_opsetid("", _OPSET)],
                                   producer_name="affordgrasp")
    onnx_model.ir_version = _IR_VERSION
    return onnx_model.SerializeToString()
