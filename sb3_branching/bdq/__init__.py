"""Branching Dueling Q-Network (issue 2/6)."""
