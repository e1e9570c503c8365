"""The book's worked examples: problems a student can hold in their head, written so that the
pages can show their source, and didactic versions of the package's filters and RTI step.
Nothing in the package imports them; the tests check each against its claims.

* :mod:`~eshpc.teaching.hybrid` - a ball on a string (chapter *Hybrid dynamics*);
* :mod:`~eshpc.teaching.clf` - a CLF-QP on a cart (chapter *Stability*);
* :mod:`~eshpc.teaching.mpc` - a pendulum MPC by RTI and IPOPT, one RTI step on the package's
  OCP (chapter *ES-HPC-MPC*);
* :mod:`~eshpc.teaching.cbf` - CBF filters on a disc and at a wall (chapter *Keeping the
  payload in view*);
* :mod:`~eshpc.teaching.filters` - a 1-D Kalman filter and its NEES, the payload EKF's and the
  quadrotor UKF's steps as plain equations (chapter *State estimation and mode detection*).
"""
