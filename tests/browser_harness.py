"""A real headless Chromium for the web view's tests (Playwright, the system browser).

The browser is the system's ``/usr/bin/chromium`` (CI installs it with apt); Playwright never
downloads one. If it is missing the test FAILS (never skips). WebGL runs on Chromium's
software rasteriser (SwiftShader through ANGLE), which needs no flag besides
``--disable-gpu``. Console messages and page errors are collected; waits are on DOM
conditions with timeouts.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pytest

CHROMIUM = Path(os.environ.get("FORMATION_CHROMIUM", "/usr/bin/chromium"))
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
VIEWPORT = {"width": 1400, "height": 860}


@dataclass
class Console:
    """What the page said: console messages (type, text) and uncaught errors."""

    messages: list[tuple[str, str]] = field(default_factory=list)
    page_errors: list[str] = field(default_factory=list)

    @property
    def errors(self) -> list[str]:
        return [text for kind, text in self.messages if kind == "error"] + self.page_errors


@contextmanager
def chromium_page(
    viewport: dict | None = None, extra_args: tuple[str, ...] = ()
) -> Iterator[tuple[object, Console]]:
    """A fresh page in headless Chromium (``extra_args`` added to its command line) and
    its console log."""
    if not CHROMIUM.exists():
        pytest.fail(f"Chromium not found at {CHROMIUM}: install it (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(
            executable_path=str(CHROMIUM), args=[*CHROMIUM_ARGS, *extra_args]
        )
        try:
            page = browser.new_page(viewport=viewport or VIEWPORT)
            console = Console()
            page.on("console", lambda m: console.messages.append((m.type, m.text)))
            page.on("pageerror", lambda e: console.page_errors.append(str(e)))
            yield page, console
        finally:
            browser.close()


SCENE_VEHICLES_JS = """
() => {
  const m = window.__viserMutable;
  if (!m) return null;
  const node = m.nodeRefFromName['/vehicles'];
  if (!node) return null;
  const out = [];
  node.traverse(o => {
    if (o.isInstancedMesh) {
      const mat = new o.matrixWorld.constructor();
      const pos = [];
      for (let i = 0; i < o.count; i++) {
        o.getMatrixAt(i, mat);
        const e = mat.elements;
        pos.push([e[12], e[13], e[14], Math.hypot(e[0], e[1], e[2])]);
      }
      out.push({count: o.count, visible: o.visible, positions: pos});
    }
  });
  return out;
}
"""
"""The instanced vehicle meshes in the browser's three.js scene: count, visibility and each
instance's position and scale (viser exposes its scene on ``window.__viserMutable``)."""


def scene_labels(page) -> list[str]:
    """Names of the label nodes under /labels in the browser's scene tree."""
    return page.evaluate(
        "() => Object.keys(window.__viserSceneTree.getState())"
        ".filter(k => k.startsWith('/labels/'))"
    )
