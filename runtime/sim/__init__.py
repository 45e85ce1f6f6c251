"""Simulation: the hybrid simulator (`simulator`), its compiled tick loop (`loop`), scenarios
(`scenario`) and what a run returns (`result`)."""
