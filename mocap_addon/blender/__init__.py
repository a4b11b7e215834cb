"""The bridge: the only engine-side code that touches bpy / gpu (scene <-> arrays, GPU renderer,
keyframes, batch entry point)."""
