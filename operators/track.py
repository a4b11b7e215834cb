"""Operators: track step."""
classes = ()
