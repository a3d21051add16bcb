"""CIPHER Blender extension (register/unregister come with the add-on issue)."""
