"""Operators: refine step."""
classes = ()
