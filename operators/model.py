"""Operators: model step."""
classes = ()
