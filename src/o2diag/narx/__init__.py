"""NARX networks (thesis §3.4, §4.5; DESIGN.md §2.5): trained open loop with MATLAB's
trainers, simulated closed loop, saved as ``.o2m`` model files."""

from o2diag.narx.committee import NARXCommittee
from o2diag.narx.model import NARX
from o2diag.narx.modelfile import load, save
from o2diag.narx.network import Network, nguyen_widrow
from o2diag.narx.trainers import TRAINERS, TrainingHistory

__all__ = ["NARX", "TRAINERS", "NARXCommittee", "Network", "TrainingHistory", "load",
           "nguyen_widrow", "save"]
