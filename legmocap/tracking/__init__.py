"""Articulated ICP solvers, first-frame initialisation, failure detection and recovery."""
