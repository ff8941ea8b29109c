"""Pieces shared by the branching algorithms: spaces, wrappers, distributions, network layers."""
