"""Panels of the Mocap sidebar tab."""
classes = ()
