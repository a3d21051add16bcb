"""The extension's panel in a real Blender window on a virtual screen (Xvfb), for .ci/real-blender:

    blender --window-geometry 0 0 W H FILE.blend --python drive_ui.py -- --state NAME --shot SHOT.png --result R.json

Checks that the extension is enabled at start-up (by the preferences ``extension install-file`` saved), opens the
3D viewport's sidebar, brings up its CIPHER tab (xdotool clicks down the sidebar's tab strip until the tab is
CIPHER: the active tab cannot be set from Python in 4.3), opens every CIPHER panel that starts closed, and waits
until every CIPHER panel and every section of the main panel has been drawn. Then it writes the screenshot
(``xwd -root | convert``: Blender's own screenshot is black on Xvfb; the screen is made tall enough for the whole
panel) and the sidebar cut from it (SHOT-panel.png). A file with imported Gaussians then shows them alone (Local
View, framed) in the shading the file was saved with, which must be Solid with the material colour, as set by
default (the import leaves it so): SHOT-gaussians.png and its viewport cut (SHOT-gaussians-view.png), for a person
to see their colours. Then it writes ``{"ok": true, ...}`` to R.json and quits. Anything else writes ``"ok":
false`` with the reason; a traceback raised while drawing is only printed by Blender, so .ci/real-blender fails
on any traceback in the output.
"""
import argparse
import importlib
import json
import subprocess
import sys
import time
from pathlib import Path

import bpy

EXTENSION = "bl_ext.user_default.cipher"
CATEGORY = "CIPHER"
TICK_S = 0.3
TIMEOUT_S = 480.0
"""Software GL is slow: on the 2-core machine (load 8-20) 23-65 s for the factory scene; the loaded one took
84-290 s while the Gaussian import switched the view to Material Preview (EEVEE compiling its shaders), 45-54 s
in Solid shading."""
TAB_STRIP_PX = 9
"""The middle of the sidebar's tab strip, pixels left of the sidebar's right edge."""
TAB_STEP_PX = 20
"""The tab strip is probed every this many pixels from its top (the shortest tab, Item, is about 40 long)."""
drawn: set = set()
"""What was drawn: CIPHER panels' idnames and the main panel's section titles."""


def _recording(name: str, draw):
    """``draw(a, b)`` that adds ``name`` to ``drawn`` (two named arguments: Blender passes a panel's ``draw`` as
    many arguments as its code names)."""
    def wrapper(a, b):
        drawn.add(name)
        return draw(a, b)
    return wrapper


def cipher_panels() -> list:
    return [cls for cls in bpy.types.Panel.__subclasses__()
            if cls.__module__.startswith(EXTENSION) and getattr(cls, "bl_category", "") == CATEGORY]


def instrument() -> set:
    """Record every CIPHER panel's and section's drawing; open the panels that start closed -> what must be drawn."""
    ui = importlib.import_module(f"{EXTENSION}.cipher_addon.blender.ui")
    ui.SECTIONS[:] = [(title, _recording(f"section {title}", draw)) for title, draw in ui.SECTIONS]
    wanted = {f"section {title}" for title, _ in ui.SECTIONS}
    for cls in cipher_panels():
        if "DEFAULT_CLOSED" in getattr(cls, "bl_options", set()):
            bpy.utils.unregister_class(cls)
            cls.bl_options = set(cls.bl_options) - {"DEFAULT_CLOSED"}
            bpy.utils.register_class(cls)
        cls.draw = _recording(f"panel {cls.bl_idname}", cls.draw)
        wanted.add(f"panel {cls.bl_idname}")
    return wanted


def sidebar():
    """-> (window, area, the sidebar region) of the largest 3D viewport, its sidebar shown."""
    window = bpy.context.window_manager.windows[0]
    area = max((a for a in window.screen.areas if a.type == "VIEW_3D"), key=lambda a: a.width * a.height)
    area.spaces.active.show_region_ui = True
    area.tag_redraw()
    return window, area, next(r for r in area.regions if r.type == "UI")


def top_left(window, region) -> tuple[int, int]:
    """The screen pixel of ``region``'s top left corner (Blender's window coordinates run up from the window's
    bottom; the window fills the screen from its top left)."""
    return window.x + region.x, window.height - (region.y + region.height)


def xdotool(window, region, dx: int, dy: int, *actions: str) -> None:
    """Point ``dx`` pixels right of ``region``'s left edge and ``dy`` below its top, then do ``actions``."""
    x, y = top_left(window, region)
    subprocess.run(["xdotool", "mousemove", str(x + dx), str(y + dy), *actions], check=True)


def screenshot(path: Path, window=None, region=None, cut: str = "panel") -> None:
    """The screen into ``path``; with ``region``, that region alone into ``path``'s ``-{cut}`` sibling too."""
    subprocess.run(f"xwd -root -silent | convert xwd:- '{path}'", shell=True, check=True)
    if region is not None:
        x, y = top_left(window, region)
        crop = f"{region.width}x{region.height}+{x}+{y}"
        subprocess.run(["convert", str(path), "-crop", crop, "+repage", str(path.with_stem(f"{path.stem}-{cut}"))],
                       check=True)


def show_gaussians_alone(window, area) -> bpy.types.Object | None:
    """The imported Gaussians (``cipher_kind`` 'gaussians') alone in ``area`` (everything else hidden, nothing
    selected, the sidebar closed), seen through the first camera their import made (else framed) -> the object, or None when the file
    holds none. Fails unless the view is in Solid shading with the material colour (the factory default, which
    the import leaves)."""
    ob = next((o for o in bpy.data.objects if o.get("cipher_kind") == "gaussians"), None)
    if ob is None:
        return None
    space = area.spaces.active
    if (space.shading.type, space.shading.color_type) != ("SOLID", "MATERIAL"):
        raise RuntimeError(f"the 3D view is in {space.shading.type} shading, colour {space.shading.color_type}, "
                           "not Solid's default (SOLID, MATERIAL)")
    for other in bpy.context.view_layer.objects:
        other.hide_set(other != ob)
        other.select_set(False)  # a selected object's outline, drawn around every point, would hide the colours
    space.show_region_ui = False
    camera = next((o for o in bpy.data.objects if o.get("cipher_kind") == "camera"
                   and o.get("cipher_source") == ob.get("cipher_source")), None)
    view = next(r for r in area.regions if r.type == "WINDOW")
    with bpy.context.temp_override(window=window, area=area, region=view):
        if camera is None:
            bpy.ops.view3d.view_selected()
        else:
            bpy.context.scene.camera = camera
            space.region_3d.view_perspective = "CAMERA"
            bpy.ops.view3d.view_center_camera()
    area.tag_redraw()
    return ob


class Drive:
    def __init__(self, args, wanted: set):
        self.args, self.wanted, self.start, self.probe, self.ready = args, wanted, time.monotonic(), 0, 0
        self.tab_found = None
        self.panel = {}
        """What the panel's picture showed, for the result."""
        self.gaussians = None
        """(window, area, object) once the imported Gaussians are shown alone (files with an import)."""

    def say(self, what: str) -> float:
        """Print ``what`` with the seconds since the start -> those seconds."""
        seconds = time.monotonic() - self.start
        print(f"drive_ui: {seconds:.1f} s: {what}", flush=True)
        return seconds

    def finish(self, ok: bool, **what) -> None:
        if not ok:  # what the screen showed, for the one who reads the failure
            screenshot(self.args.shot)
        result = {"ok": ok, "state": self.args.state, "seconds": round(time.monotonic() - self.start, 1),
                  "drawn": sorted(drawn), **what}
        self.args.result.write_text(json.dumps(result, indent=1))
        print(f"drive_ui: {json.dumps(result)}")
        bpy.ops.wm.quit_blender()

    def tick(self):
        try:
            return self.step()
        except Exception as e:  # noqa: BLE001 - any failure ends the session with its reason
            self.finish(False, error=f"{type(e).__name__}: {e}")
            raise

    def step(self):
        if time.monotonic() - self.start > TIMEOUT_S:
            self.finish(False, error=f"not drawn within {TIMEOUT_S:.0f} s: {sorted(self.wanted - drawn)}",
                        category=sidebar()[2].active_panel_category)
            return None
        if self.gaussians is not None:  # the panel's picture is taken: the Gaussians alone, once drawn
            self.ready += 1
            if self.ready < 3:
                return TICK_S
            window, area, ob = self.gaussians
            screenshot(self.args.shot.with_stem(self.args.shot.stem + "-gaussians"), window,
                       next(r for r in area.regions if r.type == "WINDOW"), cut="view")
            self.finish(True, gaussians_shown=ob.name, **self.panel)
            return None
        window, area, region = sidebar()
        if region.active_panel_category != CATEGORY:
            if self.probe == 0:
                self.say(f"the sidebar shows the {region.active_panel_category} tab")
            self.probe += TAB_STEP_PX
            if self.probe > region.height:
                self.finish(False, error=f"no {CATEGORY} tab on the sidebar's tab strip")
                return None
            drawn.clear()
            xdotool(window, region, region.width - TAB_STRIP_PX, self.probe, "click", "1")
            return TICK_S
        if self.tab_found is None:
            self.tab_found = self.say(f"the {CATEGORY} tab is up (clicked {self.probe} px down the tab strip)")
        if not self.wanted <= drawn:
            region.tag_redraw()
            return TICK_S
        self.ready += 1
        if self.ready < 3:  # let a few frames settle (icons, previews) before the picture
            return TICK_S
        screenshot(self.args.shot, window, region)
        self.panel = dict(category=region.active_panel_category, sidebar_width=region.width,
                          panels=[c.bl_idname for c in cipher_panels()])
        ob = show_gaussians_alone(window, area)
        if ob is None:
            self.finish(True, gaussians_shown=None, **self.panel)
            return None
        self.say(f"{ob.name} alone in Solid shading")
        self.gaussians, self.ready = (window, area, ob), 0
        return TICK_S


def main() -> None:
    parser = argparse.ArgumentParser(prog="drive_ui.py")
    parser.add_argument("--state", required=True, help="what the file holds (for the result)")
    parser.add_argument("--shot", type=Path, required=True)
    parser.add_argument("--result", type=Path, required=True)
    args = parser.parse_args(sys.argv[sys.argv.index("--") + 1:])
    args.result.unlink(missing_ok=True)
    if EXTENSION not in bpy.context.preferences.addons:
        args.result.write_text(json.dumps({"ok": False, "error": f"{EXTENSION} is not enabled at start-up"}))
        bpy.ops.wm.quit_blender()
        return
    drive = Drive(args, instrument())
    bpy.app.timers.register(drive.tick, first_interval=2.0)


main()
