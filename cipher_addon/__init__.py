"""CIPHER core and Blender layer."""
