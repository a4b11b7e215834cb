"""Operators: landmarks step."""
classes = ()
