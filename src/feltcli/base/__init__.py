"""Foundations every stage uses: errors, defaults, CPU cores, ordered look-ahead, output safety,
torchrun, the version.

Imports nothing from the stages above it.
"""
