"""Trainers of the learned agents (``cat-gym train``); shared pieces in ``common``."""
