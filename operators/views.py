"""Operators: views step."""
classes = ()
