"""The ``lasa`` task plugin: the LASA handwriting dataset under the protocol of ``PROTOCOL.md``.

:mod:`.task` holds the task class and the data access; ``paper_table1_angle.csv``
is the seed paper's Table 1 (Angle shape), printed beside our numbers
(:meth:`LASA.reference_table`).
"""

from .task import LASA, dataset_dir, shape_names

__all__ = ["LASA", "dataset_dir", "shape_names"]
