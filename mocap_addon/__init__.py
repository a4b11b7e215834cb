"""Markerless Mocap engine: numpy / scipy / cv2 only (never bpy).

Modules (one concept each): ``camera`` (pinhole model), ``posit``, ``triangulate``,
``calibrate`` (chapter 4 loop, focal search, bundle adjustment), ``rbf`` (deformation field),
``rig`` (generic model data, bone roles, body parts), ``skeleton`` (kinematics, DOFs),
``silhouette`` / ``curves`` / ``refine`` (chapters 5-6), ``anneal`` (appendix A),
``texture`` / ``criterion`` / ``tracker`` (chapter 7), ``jobs`` (capture/take files),
``errors`` (the one user-facing exception).
"""
__all__ = []
