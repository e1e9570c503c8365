"""Model predictive control: ES-HPC-MPC (paper Section IV, eq. MPC) and the HPA-MPC
baseline, solved by real-time iteration."""

from .controllers import BaselineMpc, EsHpcMpc, MpcController
from .ocp import BaselineWeights, MpcConfig
from .rti import QpFailure, RtiSolver

__all__ = ["EsHpcMpc", "BaselineMpc", "MpcController", "MpcConfig", "BaselineWeights", "RtiSolver", "QpFailure"]
