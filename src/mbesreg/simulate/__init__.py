"""The built-in survey simulator: seafloor, AUV, sonar and the raw files they produce."""

from .survey import SimulatorConfig, simulate_survey

__all__ = ["SimulatorConfig", "simulate_survey"]
