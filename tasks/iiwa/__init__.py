"""The ``iiwa`` task plugin: pick and place on a simulated KUKA iiwa (see ``README.md``).

Modules: :mod:`.task` (the task class), :mod:`.scene` (pybullet world),
:mod:`.demos` (demonstrations, ``data/iiwa_demos_v1.npz``), :mod:`.episode`
(control loop, brake, stop rules), :mod:`.kinematics` (serial chain, forward
kinematics, link volumes, IK for one pose), :mod:`.ikmap` (the Cartesian ->
joint-space map, built and cached), :mod:`.modulation` (the obstacle term),
:mod:`.kernels` (its compiled sum and bookkeeping),
:mod:`.plots` (the figure) and :mod:`.tracking` (a reference field for checks).
"""

from .task import IiwaPickPlace

__all__ = ["IiwaPickPlace"]
