"""Minimum-snap trajectories (Mellinger and Kumar 2011, Richter et al. 2016): the core.

Vocabulary as mav_trajectory_generation: a *vertex* is a support point of a piecewise
polynomial with the derivatives it fixes; pairs of consecutive vertices form *segments*.

Modules: :mod:`~uav_synth.mst.derivatives` (named derivative orders),
:mod:`~uav_synth.mst.vertex`, :mod:`~uav_synth.mst.polynomial` (storage convention and
evaluation), :mod:`~uav_synth.mst.problem` (the problem as data: patterns, corridors, bounds),
:mod:`~uav_synth.mst.elimination` (the fast equality-only solve, scalar and batched),
:mod:`~uav_synth.mst.qp` (the reference KKT and qpsolvers paths, ``solve_min_derivative``),
:mod:`~uav_synth.mst.planning` (flat outputs: position and yaw, one problem or a batch) and
:mod:`~uav_synth.mst.timing` (segment time allocation, feasibility).
"""
