"""The browser tests' page and fixtures: Debian's Chromium driven by Playwright against
`tendril serve` in a process of its own (``tests/served.py``); screenshots in ``out/browser/``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import httpx
import playwright.sync_api as playwright_api
import pytest

from tests.served import Served

CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]
SHOTS = Path(__file__).resolve().parent.parent / "out" / "browser"


@pytest.fixture(scope="module")
def served(browser: Any, tmp_path_factory: pytest.TempPathFactory) -> Any:
    srv = Served(tmp_path_factory.mktemp("console"), viser=True)
    yield srv
    srv.close()


@pytest.fixture(scope="module")
def browser() -> Any:
    assert CHROMIUM.exists(), "Debian's chromium is missing: ./dev test installs it (apt-get)"
    SHOTS.mkdir(parents=True, exist_ok=True)
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


class Page:
    """One browser context on the console, with the page's errors collected."""

    def __init__(
        self, browser: Any, url: str, size: Any = (1280, 800), query: str = "?view3d=0"
    ) -> None:
        self.ctx = browser.new_context(viewport={"width": size[0], "height": size[1]})
        self.page = self.ctx.new_page()
        self.errors: list[str] = []
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.goto(url + "/" + query)
        self.page.wait_for_function("window.tendril && window.tendril.ui.me !== null")
        self.page.wait_for_function("window.tendril.ui.ready === true")

    def js(self, expr: str, arg: Any = None) -> Any:
        return self.page.evaluate(expr, arg)

    def shot(self, name: str) -> None:
        self.page.screenshot(path=str(SHOTS / f"{name}.png"))

    def click_mm(self, x: float, z: float, button: str = "left") -> None:
        cx, cy = self.js("([x, z]) => window.tendril.clientXY(x, z)", [x, z])
        self.page.mouse.click(cx, cy, button=button)

    def drag_mm(self, a: tuple[float, float], b: tuple[float, float]) -> None:
        ax, ay = self.js("([x, z]) => window.tendril.clientXY(x, z)", list(a))
        bx, by = self.js("([x, z]) => window.tendril.clientXY(x, z)", list(b))
        m = self.page.mouse
        m.move(ax, ay)
        m.down()
        for k in range(1, 9):
            m.move(ax + (bx - ax) * k / 8, ay + (by - ay) * k / 8)
        m.up()

    def take_control(self, name: str = "Ana Operator") -> None:
        """Take control as an operator does: the page asks for a name the first time (the
        dialog), remembers it in the tab after."""
        self.page.click("#take")
        dlg = self.page.locator("#name-dlg")
        try:
            dlg.wait_for(state="visible", timeout=1500)
        except playwright_api.TimeoutError:
            pass  # the tab knows its name already
        else:
            self.page.fill("#opname", name)
            self.page.click("#name-ok")
        self.page.wait_for_function("window.tendril.ui.controller === window.tendril.ui.me")

    def state(self) -> str:
        return str(self.js("window.tendril.ui.latest?.state"))

    def wait_applied(self) -> None:
        """Apply's answer: 'path applied', or the page's own words for the refusal."""
        try:
            self.page.wait_for_function(
                "document.querySelector('#draw-msg').textContent.includes('applied')"
            )
        except Exception as e:
            msg = self.page.locator("#draw-msg").inner_text()
            raise AssertionError(f"not applied: the page says {msg!r}") from e

    def wait_state(self, state: str, timeout_s: float = 30) -> None:
        self.page.wait_for_function(
            f"window.tendril.ui.latest?.state === {json.dumps(state)}", timeout=timeout_s * 1000
        )

    def close(self) -> None:
        assert not self.errors, f"page errors: {self.errors}"
        self.ctx.close()


@pytest.fixture(scope="module")
def operator(
    browser: Any, served: Any
) -> Any:  # Chromium starts first: its start-up is the heaviest load
    p = Page(browser, served.url)
    yield p
    p.close()


def api(served: Served, path: str) -> Any:
    return httpx.get(served.url + "/api" + path, timeout=10).json()
