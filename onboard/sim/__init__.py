"""Scenario sources: SynthAVS worlds and its detector model (used by the bench and the simulated vehicle)."""
