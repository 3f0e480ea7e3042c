"""Foundations shared by every stage: typed config, atomic artifacts, registries, optional imports.

Everything here runs on the device side too (Python 3.10, no torch, no lerobot, no mlflow).
"""
