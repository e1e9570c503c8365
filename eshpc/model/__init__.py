"""The one symbolic model (paper Section III) and its numerical building blocks.

* :mod:`~eshpc.model.dynamics` - the hybrid quadrotor-payload dynamics, tension, camera-frame
  payload and control-affine form as CasADi expressions and Functions.
* :mod:`~eshpc.model.so3` - rotations and quaternions (CasADi and numpy).
* :mod:`~eshpc.model.camera` - the pinhole camera (projection, rendering).
* :mod:`~eshpc.model.integrators` - RK4 (one formula for the plant and the MPC).
* :mod:`~eshpc.model.fastcall` - buffer-bound calls of CasADi Functions.
"""
