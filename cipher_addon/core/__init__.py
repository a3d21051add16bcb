"""Pure core: never imports bpy."""
