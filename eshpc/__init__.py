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
* :func:`simulate` - the closed-loop runner; :class:`Record` - its saved result.
* :class:`QuadrotorSE3Controller` - a geometric quadrotor position controller.
* :func:`hover_state`, :func:`swing_state`, :func:`drop_state`, :func:`make_state`.
* :func:`fast_mode` - whether ESHPC_FAST=1 shortens runs.
"""

from .config import fast_mode
from .disturbances import PayloadMotion, StepForce, StepMoment
from .model import cable_tension, control_affine, hybrid_dynamics, payload_in_camera
from .params import SystemParams
from .plant import Plant, SimulationDiverged
from .record import Record, RecordFormatError
from .runner import simulate
from .scenarios import drop_state, hover_state, make_state, swing_state
from .se3_control import QuadrotorSE3Controller, SE3Gains
from .state import NU, NX, U, X

__version__ = "0.1.0"

__all__ = [
    "SystemParams", "X", "U", "NX", "NU",
    "hybrid_dynamics", "cable_tension", "control_affine", "payload_in_camera",
    "Plant", "SimulationDiverged", "StepForce", "StepMoment", "PayloadMotion",
    "simulate", "Record", "RecordFormatError",
    "QuadrotorSE3Controller", "SE3Gains",
    "hover_state", "swing_state", "drop_state", "make_state", "fast_mode",
]
