"""Inception v3 as a graph of Keras layers, and the order in which Keras lists them.

:func:`inception_v3_graph` runs :func:`posenet.inception.inception_v3_body` with ops that record Keras
layers (Conv2D, BatchNormalization, Activation, pooling, Concatenate) instead of computing, and
:func:`keras_layer_order` sorts them as Keras' ``model.layers`` does (by depth, not by creation): the order
in which a legacy Keras HDF5 file stores them. :mod:`posenet.weights` pairs the file's layers with the
Flax parameters through it.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

from posenet.inception import inception_v3_body, scaled_filters


@dataclasses.dataclass(frozen=True)
class GraphNode:
    """One Keras layer of the recorded graph.

    ``kind``: "input", "conv", "bn", "relu", "max_pool", "avg_pool", "concat", "global_pool", "dense".
    ``inputs``: indices of the parent nodes, in call order. ``flax_path``: the Flax module path of the
    weights (e.g. ``("ConvBN_3", "conv")``), empty for layers without weights. ``shapes``: shapes of the
    weights in Keras' storage order (Conv2D: kernel; BatchNormalization(scale=False): beta, moving_mean,
    moving_variance; Dense: kernel, bias). ``channels``: output channels.
    """

    kind: str
    inputs: tuple[int, ...]
    channels: int
    flax_path: tuple[str, ...] = ()
    shapes: tuple[tuple[int, ...], ...] = ()


@dataclasses.dataclass
class _GraphOps:
    """:class:`posenet.inception.InceptionOps` on node indices: records :func:`inception_v3_body` as
    :class:`GraphNode` s, each conv as Conv2D, BN and ReLU nodes."""

    width: float
    nodes: list = dataclasses.field(default_factory=list)
    count: int = 0

    def add(self, node: GraphNode) -> int:
        self.nodes.append(node)
        return len(self.nodes) - 1

    def conv(self, x, filters, kh, kw, strides=(1, 1), padding="SAME"):
        c_in = self.nodes[x].channels
        c = scaled_filters(filters, self.width)
        name = f"ConvBN_{self.count}"
        self.count += 1
        x = self.add(GraphNode("conv", (x,), c, (name, "conv"), ((kh, kw, c_in, c),)))
        x = self.add(GraphNode("bn", (x,), c, (name, "bn"), ((c,), (c,), (c,))))
        return self.add(GraphNode("relu", (x,), c))

    def max_pool(self, x):
        return self.add(GraphNode("max_pool", (x,), self.nodes[x].channels))

    def avg_pool(self, x):
        return self.add(GraphNode("avg_pool", (x,), self.nodes[x].channels))

    def pooled_conv(self, x, filters):
        return self.conv(self.avg_pool(x), filters, 1, 1)

    def concat(self, xs):
        return self.add(GraphNode("concat", tuple(xs), sum(self.nodes[i].channels for i in xs)))


def inception_v3_graph(
    include_top: bool = True, num_classes: int = 1000, width: float = 1.0
) -> tuple[list[GraphNode], int]:
    """Record :func:`inception_v3_body` (+ the top) as Keras layers. Returns ``(nodes, output_index)``."""
    ops = _GraphOps(width)
    x = ops.add(GraphNode("input", (), 3))
    x = inception_v3_body(ops, x)
    if include_top:
        c = ops.nodes[x].channels
        x = ops.add(GraphNode("global_pool", (x,), c))
        x = ops.add(
            GraphNode("dense", (x,), num_classes, ("predictions",), ((c, num_classes), (num_classes,)))
        )
    return ops.nodes, x


def keras_layer_order(nodes: Sequence[GraphNode], output: int) -> list[int]:
    """The order of ``model.layers`` that Keras gives this graph (and writes into legacy HDF5 files).

    Keras (``keras.src.ops.function.map_graph``, inherited from Keras 2's network mapping) walks the graph
    depth-first from the output, numbering each layer when first reached (parents in call order), sets a
    layer's depth to the longest path to the output, and lists layers by decreasing depth, ties broken by
    that traversal number. Reproduced here for a graph without shared layers.
    """
    traversal: dict[int, int] = {}
    post_order: list[int] = []
    done: set[int] = set()

    # Iterative version of the recursive DFS: number on entry, emit after all parents.
    stack: list[tuple[int, int]] = [(output, 0)]
    while stack:
        node, next_parent = stack.pop()
        if next_parent == 0:
            if node in done:
                continue
            traversal.setdefault(node, len(traversal))
        parents = nodes[node].inputs
        if next_parent < len(parents):
            stack.append((node, next_parent + 1))
            parent = parents[next_parent]
            if parent not in done:
                stack.append((parent, 0))
        else:
            done.add(node)
            post_order.append(node)

    depth: dict[int, int] = {}
    for node in reversed(post_order):
        d = depth.setdefault(node, 0)
        for parent in nodes[node].inputs:
            depth[parent] = max(d + 1, depth.get(parent, 0))
    return sorted(post_order, key=lambda n: (-depth[n], traversal[n]))

