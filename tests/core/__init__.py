"""The pure core's tests: they need neither Blender nor the generator (tests/test_layout.py checks their imports).

A package, so that a file here and its namesake in tests/generated/ can share a name."""
