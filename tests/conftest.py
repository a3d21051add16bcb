import os
import tempfile

# bpy writes into the user's Blender folder on import: keep the tests hermetic.
_home = tempfile.mkdtemp(prefix="cipher-tests-")
os.environ.setdefault("BLENDER_USER_RESOURCES", os.path.join(_home, "blender"))
os.environ.setdefault("MESA_SHADER_CACHE_DIR", os.path.join(_home, "mesa"))
