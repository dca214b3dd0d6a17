"""Data shipped with the package: the compact encoder bundle (compact/) and the demo scenario (demo/)."""
