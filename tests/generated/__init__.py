"""The core's methods measured against the generator's ground truth; needs bpy (the generator renders with it).

A package, so that a file here and its namesake in tests/core/ can share a name."""
