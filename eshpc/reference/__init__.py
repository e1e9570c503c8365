"""Payload references (paper Section VI-B): trajectories and their flat state/input.

* :mod:`~eshpc.reference.trajectories` - Lissajous, line, point-to-point, hover.
* :mod:`~eshpc.reference.flatness` - differential flatness: the full reference state.
"""
