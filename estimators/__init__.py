"""Cooperative-localization estimators of the paper, batched over vehicles (axis 0).

Dead reckoning, EKF (eq. 9-17), full-information estimation (eq. 18) and MHE with EKF arrival
cost (eq. 19-22), with IPOPT and fast batched solver backends, and the posterior Cramér-Rao
bound they are measured against, and their consistency (NEES, NIS, chi-square bands). No
environment imports: they run on recorded arrays as well.
"""

from estimators.backends import BACKENDS, FastBackend, IpoptBackend, SolveResult, make_backend
from estimators.biases import NO_BIASES, PARAMETERS, BiasModel
from estimators.consistency import chi2_band, inside_band, nees, nis
from estimators.constraints import Constraints
from estimators.dead_reckoning import DeadReckoning
from estimators.ekf import ExtendedKalmanFilter
from estimators.full_information import FullInformationEstimator
from estimators.interior_point import SolverSettings
from estimators.measurements import Fixes, Motion, Ranges, paired_ranges
from estimators.mhe import MovingHorizonEstimator, SolveStatus
from estimators.models import compose_motions, dvl_motion
from estimators.pcrlb import BiasParameters, PosteriorCRLB, pcrlb_covariances

__all__ = [
    "BACKENDS",
    "BiasModel",
    "BiasParameters",
    "NO_BIASES",
    "PARAMETERS",
    "Constraints",
    "DeadReckoning",
    "ExtendedKalmanFilter",
    "FastBackend",
    "Fixes",
    "FullInformationEstimator",
    "IpoptBackend",
    "Motion",
    "MovingHorizonEstimator",
    "PosteriorCRLB",
    "Ranges",
    "SolveResult",
    "SolveStatus",
    "SolverSettings",
    "chi2_band",
    "compose_motions",
    "dvl_motion",
    "inside_band",
    "make_backend",
    "nees",
    "nis",
    "paired_ranges",
    "pcrlb_covariances",
]
