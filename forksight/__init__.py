"""forksight: pallet identification and pick-safety for warehouse AGVs."""

__version__ = "0.1.0"
