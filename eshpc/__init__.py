"""eshpc: the ES-HPC-MPC paper (Recalde, Sarvaiya, Loianno, Li; IEEE RA-L) rebuilt
from first principles.

Public API (stable):

* :class:`SystemParams` - physical parameters (paper Table II, camera extrinsics).
* :class:`X`, :class:`U`, ``NX``, ``NU`` - named slices of the 22-state and 4-input
  vectors (paper eq. hybrid_dynamics_control_affine).
* :func:`hybrid_dynamics`, :func:`cable_tension`, :func:`control_affine`,
  :func:`payload_in_camera` - the model as CasADi Functions (paper Section III).
* :class:`Plant` - the hybrid plant simulator (RK4, real slack/taut switching).
* :class:`StepForce`, :class:`StepMoment`, :class:`PayloadMotion` - disturbances.
* :func:`simulate` - the closed-loop runner; :class:`Record` - its saved result;
  :class:`Controller`, :class:`Estimator` - what the runner flies and what it may fly on
  (protocols: bring your own, see the chapter *Using eshpc in your own work*).
* :class:`QuadrotorSE3Controller` - a geometric quadrotor position controller.
* :func:`hover_state`, :func:`swing_state`, :func:`drop_state`, :func:`make_state`.
* :func:`fast_mode` - whether ESHPC_FAST=1 shortens runs.
* References: :class:`Lissajous`, :class:`StraightLine`, :class:`PointToPoint`,
  :class:`Hover` (payload trajectories), :class:`Trajectory` (their base: write your own
  ``expr(t)``) and :func:`flat_reference` (differential flatness).
* Stability: :class:`ClfGains`, :func:`bound_matrices`, :func:`clf_functions` (paper
  Section IV-B to IV-E, with the verified corrections).
* Perception: :class:`CameraIntrinsics`, :class:`PerceptionBarrier`, :func:`default_barrier`,
  :func:`barrier_functions` (Section IV-F).
* :class:`GeometricPayloadController` - geometric tracking in both cable modes.

Imported on use (they pull in the solvers and filters):

* ``eshpc.control.mpc`` - :class:`EsHpcMpc`, :class:`BaselineMpc`, :class:`MpcConfig` (Section IV-A).
* ``eshpc.estimation`` - :class:`StateEstimator` (Section V); ``eshpc.estimation.sensors`` - the sensors.
* ``eshpc.study.flights`` - :func:`fly`, one named closed-loop flight, and :func:`summarize`.
* ``eshpc.study.table1`` - the simulation study (Table I), its variants and verdicts.
* ``eshpc.study.experiments`` - the experiments of Section VI, one function each;
  ``eshpc.viz.figures`` - their figures of record.
"""

from eshpc.runmode import fast_mode
from eshpc.sim.disturbances import PayloadMotion, StepForce, StepMoment
from eshpc.model.dynamics import cable_tension, control_affine, hybrid_dynamics, payload_in_camera
from eshpc.params import SystemParams
from eshpc.sim.plant import Plant, SimulationDiverged
from eshpc.sim.record import Record, RecordFormatError
from eshpc.sim.runner import Controller, Estimator, simulate
from eshpc.sim.initial_states import drop_state, hover_state, make_state, swing_state
from eshpc.control.quadrotor_se3 import QuadrotorSE3Controller, SE3Gains
from eshpc.state import NU, NX, U, X
from eshpc.reference.trajectories import Hover, Lissajous, PointToPoint, StraightLine, Trajectory
from eshpc.reference.flatness import FlatReference, flat_reference
from eshpc.control.lyapunov import ClfGains, bound_matrices, clf_functions
from eshpc.model.camera import CameraIntrinsics
from eshpc.control.perception import PerceptionBarrier, barrier_functions, default_barrier
from eshpc.control.payload_geometric import GeometricGains, GeometricPayloadController

__version__ = "0.1.0"

__all__ = [
    "SystemParams", "X", "U", "NX", "NU",
    "hybrid_dynamics", "cable_tension", "control_affine", "payload_in_camera",
    "Plant", "SimulationDiverged", "StepForce", "StepMoment", "PayloadMotion",
    "simulate", "Controller", "Estimator", "Record", "RecordFormatError",
    "QuadrotorSE3Controller", "SE3Gains",
    "hover_state", "swing_state", "drop_state", "make_state", "fast_mode",
    "Lissajous", "StraightLine", "PointToPoint", "Hover", "Trajectory", "FlatReference", "flat_reference",
    "ClfGains", "bound_matrices", "clf_functions",
    "CameraIntrinsics", "PerceptionBarrier", "default_barrier", "barrier_functions",
    "GeometricGains", "GeometricPayloadController",
]
