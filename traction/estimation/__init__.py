"""Raw sensors -> forces, model state and tissue parameters."""

from traction.estimation.paper import Estimate, PaperEstimator

__all__ = ["Estimate", "PaperEstimator"]
