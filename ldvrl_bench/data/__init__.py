"""Recorded data: episode recordings (full observations + actions) for ``ldvrl-run`` replays and export checks."""
