"""State estimators: the stage of the loop between the readings and the controller, which
turns each step's observation into the state (mean and standard deviation of the fridge
temperature and the battery energy) the controller plans from."""

from resilient_hems.estimate.base import Estimator
from resilient_hems.estimate.factory import make_estimator
from resilient_hems.estimate.kalman import KalmanEstimator
from resilient_hems.estimate.model import ModelEstimator

__all__ = ["Estimator", "KalmanEstimator", "ModelEstimator", "make_estimator"]
