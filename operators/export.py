"""Operators: export step."""
classes = ()
