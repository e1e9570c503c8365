"""Model predictive control: ES-HPC-MPC (paper Section IV, eq. MPC) and the HPA-MPC
baseline, solved by real-time iteration."""

from eshpc.control.mpc.controllers import BaselineMpc, EsHpcMpc, MpcController
from eshpc.control.mpc.ocp import BaselineWeights, MpcConfig
from eshpc.control.mpc.rti import QpFailure, RtiSolver

__all__ = ["EsHpcMpc", "BaselineMpc", "MpcController", "MpcConfig", "BaselineWeights", "RtiSolver", "QpFailure"]
