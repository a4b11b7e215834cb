"""Operators: build step."""
classes = ()
