"""Bulk columns the rerun SDK's own converters refuse: ``BarChart`` values for many periods in one
``send_columns`` call, built as the same arrow layout ``rr.BarChart(values)`` produces for one row; and a
bar chart's static style (abscissa and colour) built the same way.

Built by hand, they also skip what the SDK's TensorData converter does for every tensor: a ``cast`` to the
type the array already has, whose first call imports pyarrow.compute (≈ 30 ms on a recording's critical
path, ``cosim.record.writer``)."""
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


def _tensor_type():
    """The arrow type of a TensorData component: the SDK's declared one, or (an SDK without it) the type its
    converter gives a one-row bar chart."""
    if not _TENSOR:
        dt = getattr(getattr(rr.components, "TensorDataBatch", None), "_ARROW_DATATYPE", None)
        if dt is None:
            vb = next(b for b in rr.BarChart(np.zeros(2)).as_component_batches()
                      if str(b.component_descriptor()).endswith(":values"))
            dt = vb.as_arrow_array().type
        _TENSOR["type"] = dt
    return _TENSOR["type"]


def tensor_array(rows: np.ndarray):
    """n rows of 1-D float64 tensors (shape [N]) as one arrow array of the TensorData type: shape [N], no
    names, and the buffer as the ``F64`` member of its dense union, every array made with its final type."""
    import pyarrow as pa
    dt = _tensor_type()
    rows = np.ascontiguousarray(rows, dtype=np.float64)
    n, width = rows.shape
    shape = pa.ListArray.from_arrays(pa.array(np.arange(n + 1, dtype=np.int32)),
                                     pa.array(np.full(n, width, dtype=np.uint64)), type=dt.field("shape").type)
    names = pa.nulls(n, type=dt.field("names").type)
    union = dt.field("buffer").type
    f64 = [f.name for f in union].index("F64")
    inner = pa.ListArray.from_arrays(pa.array(np.arange(0, n * width + 1, width, dtype=np.int32)),
                                     pa.array(rows.ravel()), type=union[f64].type)
    children = [inner if i == f64 else pa.nulls(0, type=f.type) for i, f in enumerate(union)]
    buffer = pa.Array.from_buffers(type=union, length=n, children=children,
                                   buffers=[None, pa.array(np.full(n, f64, dtype=np.int8)).buffers()[1],
                                            pa.array(np.arange(n, dtype=np.int32)).buffers()[1]])
    array = pa.StructArray.from_arrays([shape, names, buffer], fields=list(dt))
    return array if array.type == dt else array.cast(dt)


def tensor_column(rows: np.ndarray) -> rr.ComponentColumn:
    """``BarChart:values`` for n periods at once: n rows of 1-D float64 tensors (shape [N]), the same
    arrow layout ``rr.BarChart(values)`` produces for one row."""
    return rr.ComponentColumn(rr.BarChart.descriptor_values(), _ArrowBatch(tensor_array(rows)))


def bar_chart_style(abscissa: np.ndarray, color: Any) -> list[rr.DescribedComponentBatch]:
    """A bar chart's ``BarChart:color`` and ``BarChart:abscissa``, the components of
    ``rr.BarChart(values, abscissa=abscissa, color=color)`` other than its values, in that order."""
    return [rr.DescribedComponentBatch(rr.components.ColorBatch(color), rr.BarChart.descriptor_color()),
            rr.DescribedComponentBatch(_ArrowBatch(tensor_array(np.asarray(abscissa, np.float64)[None, :])),
                                       rr.BarChart.descriptor_abscissa())]
