"""Bundled demo scenario (data files; see mission.yaml)."""
