"""Bulk columns the rerun SDK's own converters refuse: ``BarChart`` values for many periods in one
``send_columns`` call, built as the same arrow layout ``rr.BarChart(values)`` produces for one row."""
from __future__ import annotations

from typing import Any

import numpy as np
import rerun as rr


class _ArrowBatch:
    """A ready-made arrow array in the ``ComponentBatchLike`` shape ``ComponentColumn`` expects."""

    def __init__(self, array) -> None:
        self.array = array

    def as_arrow_array(self):
        return self.array


_TENSOR: dict[str, Any] = {}


def tensor_column(rows: np.ndarray) -> rr.ComponentColumn:
    """``BarChart:values`` for n periods at once: n rows of 1-D float64 tensors (shape [N]), the same
    arrow layout ``rr.BarChart(values)`` produces for one row."""
    import pyarrow as pa
    from rerun._unions import build_dense_union
    if not _TENSOR:
        vb = next(b for b in rr.BarChart(np.zeros(2)).as_component_batches()
                  if str(b.component_descriptor()).endswith(":values"))
        _TENSOR.update(descriptor=vb.component_descriptor(), type=vb.as_arrow_array().type)
    dt = _TENSOR["type"]
    rows = np.ascontiguousarray(rows, dtype=np.float64)
    n, width = rows.shape
    shape = pa.ListArray.from_arrays(pa.array(np.arange(n + 1, dtype=np.int32)),
                                     pa.array(np.full(n, width, dtype=np.uint64)), type=dt.field("shape").type)
    names = pa.nulls(n, type=dt.field("names").type)
    inner = pa.ListArray.from_arrays(pa.array(np.arange(0, n * width + 1, width, dtype=np.int32)),
                                     pa.array(rows.ravel()))
    buffer = build_dense_union(dt.field("buffer").type, "F64", inner)
    array = pa.StructArray.from_arrays([shape, names, buffer], fields=list(dt)).cast(dt)
    return rr.ComponentColumn(_TENSOR["descriptor"], _ArrowBatch(array))
