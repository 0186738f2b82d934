"""A rotatable 3D view for the report pages: our own small WebGL viewer, inlined in the page.

:func:`viewer_html` returns one HTML fragment (a canvas, its layer switches and colour legend,
and an inline script with the data base64-encoded) that needs nothing from the network: the page
works from a USB stick. Layers are triangle meshes (drawn flat-shaded, per-vertex colours) or
point clouds (per-point colours); a layer drawn ``behind`` is pushed back in depth so a shell
lying on it (the predicted shell on its target) wins where they coincide.

Mouse: drag turns the view, the wheel zooms, a double click resets it (touch drag works too).
The canvas keeps its drawing buffer, so a screenshot or ``readPixels`` sees the picture.

Example
-------
>>> V, F = make_example("mask")
>>> layer = ViewLayer("target", V, np.full((len(V), 3), 200, np.uint8), triangles=F)
>>> html = viewer_html("shell-view", [layer], legend_mm=5.0)
>>> html[:html.index("</canvas>")]
'<div class="view3d"><canvas id="shell-view" width="960" height="600">'
>>> f'"count": {3 * len(F)}' in html   # drawn flat-shaded: three corners per triangle
True
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass
from html import escape

import numpy as np

#: Points drawn at most per cloud layer: a scan of millions of points would make a page of tens of
#: MB; the view keeps a seeded random subset (the statistics use every point).
MAX_VIEW_POINTS = 200_000

#: The legend's ramp, the same stops as :func:`freeshell_fab.fidelity.evaluate.error_colors`.
_RAMP_CSS = "linear-gradient(to right, #0000ff, #00ffff, #00ff00, #ffff00, #ff0000)"


@dataclass(frozen=True)
class ViewLayer:
    """One thing to draw: ``positions`` (n, 3) mm, ``colors`` (n, 3) uint8, ``triangles`` (m, 3)
    indices into positions (None: a point cloud), shown at start unless ``visible`` is False,
    pushed back in depth when ``behind``."""

    name: str
    positions: np.ndarray
    colors: np.ndarray
    triangles: np.ndarray | None = None
    visible: bool = True
    behind: bool = False


def _b64(array: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(array).tobytes()).decode("ascii")


def _layer_data(layer: ViewLayer, rng: np.random.Generator) -> dict:
    """A layer as the script reads it: flat (per corner) float32 positions and uint8 colours."""
    positions = np.asarray(layer.positions, dtype=np.float64).reshape(-1, 3)
    colors = np.asarray(layer.colors, dtype=np.uint8).reshape(-1, 3)
    if layer.triangles is not None:
        corners = np.asarray(layer.triangles, dtype=np.int64).reshape(-1)
        positions, colors = positions[corners], colors[corners]
    elif len(positions) > MAX_VIEW_POINTS:
        keep = np.sort(rng.choice(len(positions), MAX_VIEW_POINTS, replace=False))
        positions, colors = positions[keep], colors[keep]
    return {
        "name": layer.name,
        "mesh": layer.triangles is not None,
        "visible": layer.visible,
        "behind": layer.behind,
        "count": len(positions),
        "positions": _b64(positions.astype("<f4")),
        "colors": _b64(colors),
    }


def viewer_html(view_id: str, layers: list[ViewLayer], legend_mm: float | None = None, caption: str = "") -> str:
    """The HTML fragment of a 3D view of ``layers`` (see the module docstring).

    ``view_id`` names the canvas element (unique in the page); ``legend_mm`` draws the colour ramp
    from 0 mm (blue) to that distance (red); ``caption`` is a line under the view.

    Example
    -------
    >>> from freeshell_fab.fidelity.evaluate import error_colors
    >>> P = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0]])   # three scan points, mm
    >>> d = np.array([0.0, 2.5, 5.0])   # their distances to the target, mm
    >>> error_colors(d, 5.0)
    array([[  0,   0, 255], [  0, 255,   0], [255,   0,   0]], dtype=uint8)
    >>> '<canvas id="v"' in viewer_html("v", [ViewLayer("scan", P, error_colors(d), visible=True)], 5.0)
    True
    """
    rng = np.random.default_rng(0)
    data = [_layer_data(layer, rng) for layer in layers]
    switches = "".join(
        f'<label><input type="checkbox" data-layer="{k}"{" checked" if layer.visible else ""}> {escape(layer.name)}</label>'
        for k, layer in enumerate(layers)
    )
    legend = ""
    if legend_mm is not None:
        legend = (f'<span class="legend"><span>0 mm</span><span class="ramp" style="background:{_RAMP_CSS}"></span>'
                  f"<span>{legend_mm:g} mm</span></span>")
    script = _SCRIPT.replace("__ID__", json.dumps(view_id)).replace("__LAYERS__", json.dumps(data))
    return (
        f'<div class="view3d"><canvas id="{escape(view_id)}" width="960" height="600"></canvas>'
        f'<div class="view-controls">{switches}{legend}'
        '<span class="muted">drag to turn, wheel to zoom, double-click to reset</span></div>'
        + (f'<p class="muted">{escape(caption)}</p>' if caption else "")
        + f"<script>{script}</script></div>"
    )


#: CSS for the view (the pages add it to their own).
VIEWER_CSS = """
.view3d canvas { width:100%; height:auto; max-height:600px; background:#f0f3f7; border-radius:8px;
                 border:1px solid var(--line, #dde2ea); touch-action:none; cursor:grab; }
.view-controls { display:flex; flex-wrap:wrap; gap:6px 18px; align-items:center; margin-top:8px; font-size:14px; }
.legend { display:inline-flex; align-items:center; gap:6px; }
.legend .ramp { display:inline-block; width:160px; height:12px; border-radius:3px; }
"""

# The viewer itself: WebGL 1, one program, flat normals computed here from the triangle corners.
_SCRIPT = r"""
(function () {
  var canvas = document.getElementById(__ID__), layers = __LAYERS__;
  var gl = canvas.getContext("webgl", {preserveDrawingBuffer: true, antialias: true});
  if (!gl) {
    canvas.insertAdjacentHTML("afterend", "<p class='muted'>This browser cannot draw WebGL: the 3D view is not shown.</p>");
    return;
  }
  function decode(text, Type) {
    var bytes = atob(text), buffer = new Uint8Array(bytes.length);
    for (var i = 0; i < bytes.length; i++) buffer[i] = bytes.charCodeAt(i);
    return new Type(buffer.buffer);
  }
  function compile(type, source) {
    var shader = gl.createShader(type);
    gl.shaderSource(shader, source);
    gl.compileShader(shader);
    return shader;
  }
  var program = gl.createProgram();
  gl.attachShader(program, compile(gl.VERTEX_SHADER,
    "attribute vec3 p; attribute vec3 n; attribute vec3 c; uniform mat4 mvp; uniform mat4 view;" +
    "uniform float size; varying vec3 colour;" +
    "void main() { gl_Position = mvp * vec4(p, 1.0); gl_PointSize = size;" +
    "  float lit = 1.0; if (dot(n, n) > 0.5) { lit = 0.35 + 0.65 * abs((view * vec4(n, 0.0)).z); }" +
    "  colour = c * lit; }"));
  gl.attachShader(program, compile(gl.FRAGMENT_SHADER,
    "precision mediump float; varying vec3 colour; void main() { gl_FragColor = vec4(colour, 1.0); }"));
  gl.linkProgram(program);
  gl.useProgram(program);
  var loc = {p: gl.getAttribLocation(program, "p"), n: gl.getAttribLocation(program, "n"),
             c: gl.getAttribLocation(program, "c"), mvp: gl.getUniformLocation(program, "mvp"),
             view: gl.getUniformLocation(program, "view"), size: gl.getUniformLocation(program, "size")};
  var lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  layers.forEach(function (layer) {
    var p = decode(layer.positions, Float32Array), c = decode(layer.colors, Uint8Array);
    var n = new Float32Array(p.length);
    if (layer.mesh) {
      for (var t = 0; t < p.length; t += 9) {
        var ax = p[t + 3] - p[t], ay = p[t + 4] - p[t + 1], az = p[t + 5] - p[t + 2];
        var bx = p[t + 6] - p[t], by = p[t + 7] - p[t + 1], bz = p[t + 8] - p[t + 2];
        var nx = ay * bz - az * by, ny = az * bx - ax * bz, nz = ax * by - ay * bx;
        var len = Math.sqrt(nx * nx + ny * ny + nz * nz) || 1;
        for (var k = 0; k < 3; k++) { n[t + 3 * k] = nx / len; n[t + 3 * k + 1] = ny / len; n[t + 3 * k + 2] = nz / len; }
      }
    }
    for (var i = 0; i < p.length; i++) { lo[i % 3] = Math.min(lo[i % 3], p[i]); hi[i % 3] = Math.max(hi[i % 3], p[i]); }
    layer.buffers = [[p, loc.p, 3, gl.FLOAT, false], [n, loc.n, 3, gl.FLOAT, false], [c, loc.c, 3, gl.UNSIGNED_BYTE, true]]
      .map(function (b) { var id = gl.createBuffer(); gl.bindBuffer(gl.ARRAY_BUFFER, id); gl.bufferData(gl.ARRAY_BUFFER, b[0], gl.STATIC_DRAW); return [id].concat(b.slice(1)); });
  });
  var centre = [0, 1, 2].map(function (i) { return isFinite(lo[i]) ? (lo[i] + hi[i]) / 2 : 0; });
  var radius = Math.max(1e-3, Math.sqrt([0, 1, 2].reduce(function (s, i) { return isFinite(lo[i]) ? s + Math.pow(hi[i] - lo[i], 2) : s; }, 0)) / 2);
  var view = {};
  function reset() { view.yaw = 0.5; view.pitch = -0.9; view.distance = 3.6 * radius; }
  function multiply(a, b) {  // column-major 4x4: a * b
    var out = new Float32Array(16);
    for (var col = 0; col < 4; col++) for (var row = 0; row < 4; row++) {
      var s = 0; for (var k = 0; k < 4; k++) s += a[k * 4 + row] * b[col * 4 + k]; out[col * 4 + row] = s;
    }
    return out;
  }
  function draw() {
    var w = canvas.clientWidth || canvas.width, h = canvas.clientHeight || canvas.height;
    var dpr = window.devicePixelRatio || 1;
    if (canvas.width !== Math.round(w * dpr)) { canvas.width = Math.round(w * dpr); canvas.height = Math.round(w * dpr * 0.625); }
    gl.viewport(0, 0, canvas.width, canvas.height);
    gl.clearColor(0.94, 0.95, 0.97, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.enable(gl.DEPTH_TEST);
    var cy = Math.cos(view.yaw), sy = Math.sin(view.yaw), cp = Math.cos(view.pitch), sp = Math.sin(view.pitch);
    // turn about the up axis (y), then tilt towards the viewer, then step back from the centre
    var turn = new Float32Array([cy, sp * sy, -cp * sy, 0, 0, cp, sp, 0, sy, -sp * cy, cp * cy, 0, 0, 0, 0, 1]);
    var move = new Float32Array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, -centre[0], -centre[1], -centre[2], 1]);
    var back = new Float32Array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, -view.distance, 1]);
    var near = Math.max(view.distance - 2 * radius, radius * 0.01), far = view.distance + 2 * radius;
    var f = 1 / Math.tan(0.3), aspect = canvas.width / canvas.height;
    var project = new Float32Array([f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) / (near - far), -1, 0, 0, 2 * far * near / (near - far), 0]);
    gl.uniformMatrix4fv(loc.mvp, false, multiply(project, multiply(back, multiply(turn, move))));
    gl.uniformMatrix4fv(loc.view, false, turn);
    gl.uniform1f(loc.size, 2.0 * dpr);
    layers.forEach(function (layer) {
      if (!layer.visible || !layer.count) return;
      layer.buffers.forEach(function (b) { gl.bindBuffer(gl.ARRAY_BUFFER, b[0]); gl.enableVertexAttribArray(b[1]); gl.vertexAttribPointer(b[1], b[2], b[3], b[4], 0, 0); });
      if (layer.behind) { gl.enable(gl.POLYGON_OFFSET_FILL); gl.polygonOffset(2, 2); } else { gl.disable(gl.POLYGON_OFFSET_FILL); }
      gl.drawArrays(layer.mesh ? gl.TRIANGLES : gl.POINTS, 0, layer.count);
    });
    canvas.setAttribute("data-drawn", "1");
  }
  var pending = false;
  function redraw() { if (!pending) { pending = true; requestAnimationFrame(function () { pending = false; draw(); }); } }
  var last = null;
  canvas.addEventListener("pointerdown", function (e) { last = [e.clientX, e.clientY]; canvas.setPointerCapture(e.pointerId); });
  canvas.addEventListener("pointermove", function (e) {
    if (!last) return;
    view.yaw += (e.clientX - last[0]) * 0.01;
    view.pitch = Math.max(-1.55, Math.min(1.55, view.pitch + (e.clientY - last[1]) * 0.01));
    last = [e.clientX, e.clientY]; redraw();
  });
  canvas.addEventListener("pointerup", function () { last = null; });
  canvas.addEventListener("wheel", function (e) { e.preventDefault(); view.distance *= Math.exp(e.deltaY * 0.001); redraw(); }, {passive: false});
  canvas.addEventListener("dblclick", function () { reset(); redraw(); });
  canvas.parentNode.querySelectorAll("input[data-layer]").forEach(function (box) {
    box.addEventListener("change", function () { layers[+box.getAttribute("data-layer")].visible = box.checked; redraw(); });
  });
  window.addEventListener("resize", redraw);
  reset();
  draw();
})();
"""
