"""The play page in headless Chromium (Debian's chromium and chromedriver, driven by
selenium; no browser is downloaded): a participant's consent, the introduction's
salad, the practice round, a persona, one scored round and the questionnaire, checked
against what the page shows and what the study database holds; and demo mode's belief
panel. The server is uvicorn on a free loopback port, in a thread of this process,
over the package's compiled pools (the play tests' run has trustpomdp only, which the
command line refuses). Screenshots of the kitchen and the demo panel are kept in the
test's folder (the path is printed: pytest -s)."""

import contextlib
import re
import socket
import threading
import time
from pathlib import Path

import pytest

CHROMIUM, CHROMEDRIVER = Path("/usr/bin/chromium"), Path("/usr/bin/chromedriver")
pytest.importorskip("selenium", reason="the browser tests need selenium (pip)")
for _exe in (CHROMIUM, CHROMEDRIVER):
    if not _exe.is_file():
        pytest.skip(
            f"the browser tests need {_exe} (apt-get install chromium chromium-driver)",
            allow_module_level=True,
        )

from selenium import webdriver  # noqa: E402
from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.action_chains import ActionChains  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

from jaxtrust.kitchen import layout  # noqa: E402
from jaxtrust.kitchen.constants import Action  # noqa: E402
from jaxtrust.play.engine import KEYS  # noqa: E402
from jaxtrust.play.server import Settings, create_app  # noqa: E402
from jaxtrust.study.schema import ATTENTION_ANSWER, SCALE, StudyDB  # noqa: E402

STEPS = 200  # a round's and a practice round's steps (the server's defaults)
WAIT_S = 60.0  # the longest wait for the page (a machine busy with training)
BROWSER_KEYS = {
    "up": Keys.ARROW_UP,
    "down": Keys.ARROW_DOWN,
    "left": Keys.ARROW_LEFT,
    "right": Keys.ARROW_RIGHT,
    "stay": Keys.SPACE,
}
STATUS = re.compile(r"(Practice round · )?Score (\S+)(?: · Steps left (\d+))?")


@contextlib.contextmanager
def serve(tmp_path, pools, mode):
    """The app as the command line makes it (default steps, one layout, one round
    per task, no key dropped as too soon), served by uvicorn on a free port in a
    thread; yields (url, database path); the server is stopped on exit."""
    import uvicorn

    settings = Settings(
        mode=mode,
        max_players=2,  # the pools' slots
        rounds_per_task=1,
        min_key_ms=0.0,  # the driver sends keys faster than a person
        layouts=("divided_room",),
        run_digest="browser",
    )
    db = tmp_path / "study.sqlite"
    StudyDB.create(db, rounds_per_task=1).close()
    lay = {"divided_room": layout.load("divided_room")}
    app = create_app(settings, pools, lay, db)
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    config = uvicorn.Config(
        app, ws_max_size=4096, log_level="warning", timeout_graceful_shutdown=5
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]})
    thread.start()
    try:
        deadline = time.monotonic() + WAIT_S
        while not server.started:
            assert thread.is_alive() and time.monotonic() < deadline, "no server"
            time.sleep(0.05)
        yield f"http://127.0.0.1:{sock.getsockname()[1]}/", db
    finally:
        server.should_exit = True
        thread.join(30)
        sock.close()
        assert not thread.is_alive(), "the server did not stop"


@pytest.fixture
def browser():
    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-dev-shm-usage",
        "--window-size=1280,1024",
    ):
        options.add_argument(arg)
    # the driver's path given: selenium's driver manager is not asked for one
    driver = webdriver.Chrome(options=options, service=Service(str(CHROMEDRIVER)))
    try:
        yield driver
    finally:
        driver.quit()


@pytest.fixture(scope="module")
def shots(tmp_path_factory):
    """The folder the screenshots are kept in."""
    out = tmp_path_factory.mktemp("browser_screenshots")
    print(f"\n[browser screenshots] {out}")
    return out


def wait(driver, what, timeout=WAIT_S):
    """what(driver)'s first true value within timeout seconds."""
    return WebDriverWait(driver, timeout, poll_frequency=0.05).until(what)


def page_text(driver) -> str:
    return driver.execute_script("return document.getElementById('page').innerText")


def on_page(driver, text: str):
    """Waits for the page (not the game) showing `text`."""
    wait(driver, lambda d: d.find_element(By.ID, "page").is_displayed())
    wait(driver, lambda d: text in page_text(d))


def status(driver) -> tuple[float, int | None] | None:
    """(score, steps left or None) of the game's status line; None before a game."""
    script = "return document.getElementById('status').textContent"
    m = STATUS.fullmatch(driver.execute_script(script).strip())
    return m and (float(m[2]), None if m[3] is None else int(m[3]))


def practice_shown(driver) -> bool:
    """Whether the status line names a practice round."""
    script = "return document.getElementById('status').textContent"
    return driver.execute_script(script).startswith("Practice round · ")


def steps_left(driver, n) -> bool:
    return (status(driver) or (None, -1))[1] == n


def in_game(driver, left):
    """Waits for the game shown with `left` steps left (None: the introduction)."""
    wait(driver, lambda d: d.find_element(By.ID, "kitchen").is_displayed())
    wait(driver, lambda d: steps_left(d, left))


def press(driver, keys):
    """The keys (engine.KEYS names) to the page, in order: one keydown each."""
    ActionChains(driver).send_keys(*(BROWSER_KEYS[k] for k in keys)).perform()


def click(driver, label: str):
    driver.find_element(By.XPATH, f"//button[normalize-space()='{label}']").click()


def belief_hidden(driver) -> bool:
    return driver.execute_script("return document.getElementById('belief').hidden")


def through_the_introduction(driver, url, salad):
    """From the consent page to the first task's practice round, its first frame
    shown: the introduction's teammate does not move, the salad ends it."""
    driver.get(url)
    on_page(driver, "Press Continue if you agree")
    click(driver, "Continue")
    in_game(driver, None)
    assert status(driver) == (0.0, None) and belief_hidden(driver)
    assert not practice_shown(driver)  # the introduction says so on its own page
    press(driver, salad)  # its last key, the delivery, ends the introduction
    on_page(driver, "Well done")
    click(driver, "Continue")
    on_page(driver, "A new task with the teammate of this colour")
    assert "Teammate colour" in page_text(driver)
    click(driver, "Continue")
    in_game(driver, STEPS)


def test_a_participant_plays_a_task_in_the_browser(
    tmp_path, pools, browser, salad, shots
):
    with serve(tmp_path, pools, "study") as (url, db_path):
        through_the_introduction(browser, url, salad)
        assert practice_shown(browser)
        press(browser, ["stay"] * STEPS)  # the practice round, waiting throughout
        on_page(browser, "Describe the persona")
        browser.find_element(By.TAG_NAME, "textarea").send_keys("a careful chef")
        click(browser, "Start")
        in_game(browser, STEPS)
        assert not practice_shown(browser)  # the scored round
        # the scored round: the salad (the kitchen shot holding the chopped lettuce),
        # then waits until the last step
        press(browser, salad[:12])
        wait(browser, lambda d: steps_left(d, STEPS - 12))
        assert browser.find_element(By.ID, "kitchen").screenshot(
            str(shots / "kitchen.png")
        )
        press(browser, salad[12:] + ["stay"] * (STEPS - 1 - len(salad)))
        wait(browser, lambda d: steps_left(d, 1))
        assert belief_hidden(browser)  # study mode shows no belief
        shown, _ = status(browser)
        press(browser, ["stay"])
        on_page(browser, "How far do you agree")
        # the questionnaire: the seven items 1..7 in turn, the attention item Neutral
        items = browser.find_elements(By.CSS_SELECTOR, "form .item")
        assert len(items) == 8 and "select Neutral" in items[-1].text
        ratings = [1, 2, 3, 4, 5, 6, 7]
        for i, v in enumerate([*ratings, ATTENTION_ANSWER]):
            label = items[i].find_elements(By.TAG_NAME, "label")[v - 1]
            assert label.text == SCALE[v - 1]
            label.click()
            radio = label.find_element(By.TAG_NAME, "input")
            assert radio.is_selected() and radio.get_attribute("value") == str(v)
        click(browser, "Submit & Continue")
        on_page(browser, "A new task with the teammate of this colour")  # the second
    with StudyDB.open(db_path, readonly=True) as db:
        ((pid, _, rid, slot, row, _, lay, digest, *_),) = db.rows("participants")[1]
        assert (rid, slot, row, lay, digest) == (None, 0, 0, "divided_room", "browser")
        # the introduction: the salad's steps, ended by its delivery
        ((_, i_pid, taken, delivered, complete, *_),) = db.rows("introductions")[1]
        assert (i_pid, taken, delivered, complete) == (pid, len(salad), 1, 1)
        intro_humans = [s[3] for s in db.rows("intro_steps")[1]]
        assert all(
            h in (KEYS[k], Action.INTERACT)
            for h, k in zip(intro_humans, salad, strict=True)
        )
        rounds = list(db.rows("rounds")[1])
        # (task, method, round, practice, complete): the practice, the scored round
        assert [(r[2], r[3], r[5], r[6], r[8]) for r in rounds] == [
            (0, "trustpomdp", 0, 1, 1),
            (0, "trustpomdp", 0, 0, 1),
        ]
        steps = list(db.rows("steps")[1])
        for r in rounds:
            assert [s[1] for s in steps if s[0] == r[0]] == list(range(STEPS))
        scored = [s for s in steps if s[0] == rounds[1][0]]
        # the browser's keys as the kitchen ran them: the salad's arrows, then waits
        # (an arrow towards a station is an interaction)
        humans = [s[3] for s in scored]
        assert all(
            h in (KEYS[k], Action.INTERACT)
            for h, k in zip(humans[: len(salad)], salad, strict=True)
        )
        assert humans[len(salad) :] == [int(Action.STAY)] * (STEPS - len(salad))
        assert int(Action.INTERACT) in humans[: len(salad)]
        total = sum(s[6] for s in scored)
        assert rounds[1][7] == pytest.approx(total)
        # the page's score before the last step is the total less that step
        assert shown == pytest.approx(total - scored[-1][6])
        assert all(s[8] is not None for s in scored)  # the TrustPOMDP belief
        assert [(p[1], p[2], p[3]) for p in db.rows("personas")[1]] == [
            (rounds[1][0], "a careful chef", 0)
        ]
        ((_, a_pid, task, method, *answers),) = db.rows("answers")[1]
        assert (a_pid, task, method) == (pid, 0, "trustpomdp")
        assert answers[:9] == [*ratings, ATTENTION_ANSWER, 1]  # attention passed


def test_demo_mode_shows_the_belief_panel(tmp_path, pools, browser, salad, shots):
    with serve(tmp_path, pools, "demo") as (url, db_path):
        through_the_introduction(browser, url, salad)  # no panel in the introduction
        assert belief_hidden(browser)  # the round's first frame: no step, no belief
        press(browser, ["stay"])
        wait(browser, lambda d: steps_left(d, STEPS - 1))
        panel = browser.find_element(By.ID, "belief")
        assert panel.is_displayed() and "Teammate's belief about you" in panel.text
        first = panel.text
        # the belief moves at the participant's put-downs (trust.belief): the salad
        # puts the lettuce on the board and delivers
        press(browser, salad)
        n = 1 + len(salad)
        wait(browser, lambda d: steps_left(d, STEPS - n))
        panel = browser.find_element(By.ID, "belief")
        rows = panel.text.splitlines()[1:]
        assert [r.split()[0] for r in rows] == ["A", "B", "I"]
        means = [float(r.split()[1]) for r in rows]
        assert all(0 <= m <= 1 for m in means) and panel.text != first
        # the curve of the means: one point per step of the round, the last one shown
        history = browser.execute_script("return beliefHistory")
        assert len(history) == n
        assert history[-1] == pytest.approx(means, abs=0.0051)  # shown to 2 decimals
        assert panel.find_element(By.TAG_NAME, "canvas").is_displayed()
        assert browser.find_element(By.ID, "game").screenshot(str(shots / "demo.png"))
    with StudyDB.open(db_path, readonly=True) as db:
        steps = list(db.rows("steps")[1])  # the practice round's, so far
        assert [s[1] for s in steps] == list(range(n))
        # the panel shows the recorded belief after the last step, to 2 decimals
        assert steps[-1][8:11] == pytest.approx(means, abs=0.0051)
