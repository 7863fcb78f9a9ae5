"""Hydra configs of densephys, shipped as package data (``pkg://densephys.conf``)."""
