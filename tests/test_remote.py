"""`eval/remote.py`, the simulator-client plumbing shared by LIBERO and MetaWorld, with stand-in clients (this
Python, no simulator): the JSON-line events, the error on a non-zero exit with the client's stderr tail, the
timeout, SIGTERM of the parent stopping the client, the venv lookup, and `summarize`'s intervals. Seconds each."""

import json
import os
import pathlib
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from mint_jax.errors import EXIT_TERMINATED, ConfigError
from mint_jax.eval import remote
from mint_jax.eval.report import wilson
from tests.fixtures import REPO_ROOT


def script(tmp_path, body: str) -> pathlib.Path:
    path = tmp_path / "client.py"
    path.write_text(textwrap.dedent(body))
    return path


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def wait_gone(pid: int, seconds: float = 15) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if not alive(pid):
            return True
        time.sleep(0.1)
    return False


def test_events_are_the_json_objects_with_a_type_everything_else_is_not(tmp_path):
    client = script(
        tmp_path,
        """
        import json, sys
        print(json.dumps({"type": "progress", "step": 1}), flush=True)
        print("a library's chatter", flush=True)
        print(json.dumps({"no": "type"}))
        print("{not json")
        print("to stderr", file=sys.stderr)
        print(json.dumps({"type": "episode", "task": "t", "success": True, "steps": 3, "argv": sys.argv[1:]}))
        """,
    )
    seen = []
    events = remote.run_client(sys.executable, client, ["--x", 1], on_event=seen.append)
    assert (
        events
        == seen
        == [
            {"type": "progress", "step": 1},
            {"type": "episode", "task": "t", "success": True, "steps": 3, "argv": ["--x", "1"]},
        ]
    )


def test_a_failing_client_raises_with_its_error_and_last_stderr_lines(tmp_path):
    client = script(
        tmp_path,
        """
        import json, sys
        for i in range(30):
            print(f"line {i}", file=sys.stderr)
        print(json.dumps({"type": "error", "message": "ValueError: no such task"}))
        sys.exit(3)
        """,
    )
    with pytest.raises(remote.ClientError) as e:
        remote.run_client(sys.executable, client, [])
    msg = str(e.value)
    assert msg.startswith("client.py exited with status 3: ValueError: no such task\n"), msg
    assert "  | line 29" in msg and "  | line 10" in msg and "line 9\n" not in msg  # the last 20 lines
    assert e.value.exit_code == 2


def test_a_missing_script_or_python_is_one_line(tmp_path):
    with pytest.raises(remote.ClientError, match="client script .*nope.py not found"):
        remote.run_client(sys.executable, tmp_path / "nope.py", [])
    client = script(tmp_path, "print(1)\n")
    with pytest.raises(remote.ClientError, match="cannot run .*no-python client.py"):
        remote.run_client(tmp_path / "no-python", client, [])


def test_the_timeout_stops_the_client(tmp_path):
    pid_file = tmp_path / "pid"
    client = script(
        tmp_path, f"import os, time\nopen({str(pid_file)!r}, 'w').write(str(os.getpid()))\ntime.sleep(60)\n"
    )
    t0 = time.monotonic()
    with pytest.raises(remote.ClientError, match="ran past its timeout of 2 s"):
        remote.run_client(sys.executable, client, [], timeout=2)
    assert time.monotonic() - t0 < 20
    assert wait_gone(int(pid_file.read_text()))


def test_sigterm_of_the_parent_stops_the_client(tmp_path):
    pid_file = tmp_path / "pid"
    client = script(
        tmp_path, f"import os, time\nopen({str(pid_file)!r}, 'w').write(str(os.getpid()))\ntime.sleep(60)\n"
    )
    parent_code = (
        "import sys\nfrom mint_jax.eval import remote\n"
        "try:\n    remote.run_client(sys.executable, sys.argv[1], [])\n"
        "except remote.Terminated as e:\n    print(e, flush=True)\n    sys.exit(e.exit_code)\n"
    )
    parent = subprocess.Popen(
        [sys.executable, "-c", parent_code, str(client)], cwd=REPO_ROOT, stdout=subprocess.PIPE, text=True
    )
    try:
        end = time.monotonic() + 60
        while not pid_file.exists() or not pid_file.read_text():
            assert time.monotonic() < end and parent.poll() is None, "the client did not start"
            time.sleep(0.1)
        child = int(pid_file.read_text())
        parent.send_signal(signal.SIGTERM)
        out, _ = parent.communicate(timeout=30)
    finally:
        parent.kill()
    assert parent.returncode == EXIT_TERMINATED and "terminated (SIGTERM)" in out
    assert wait_gone(child)


def test_env_python_names_the_make_target(monkeypatch, tmp_path):
    monkeypatch.setenv("MINT_FOO_PYTHON", str(tmp_path / "python"))
    with pytest.raises(ConfigError, match=r"no foo environment: \$MINT_FOO_PYTHON=.*python does not exist "):
        remote.env_python("foo")
    monkeypatch.delenv("MINT_FOO_PYTHON")
    with pytest.raises(ConfigError, match=r"\.venv-foo/bin/python does not exist \(run `make foo-env`"):
        remote.env_python("foo")
    monkeypatch.setenv("MINT_FOO_PYTHON", sys.executable)
    assert remote.env_python("foo") == pathlib.Path(sys.executable)


def test_summarize_per_task_and_per_group_with_wilson_intervals():
    def ep(task, group, success, steps):
        return {"type": "episode", "task": task, "suite": group, "success": success, "steps": steps, "prompt": task}

    episodes = [ep("a", "s1", True, 10), ep("a", "s1", False, 50), ep("a", "s1", True, 20)]
    episodes += [ep("b", "s1", False, 50)] * 4 + [ep("c", "s2", True, 5)]
    res = remote.summarize(episodes, group_key="suite")
    assert json.loads(json.dumps(res)) == res  # results.json-ready
    a = res["tasks"]["a"]
    assert (a["episodes"], a["successes"], a["success_rate"]) == (3, 2, 2 / 3)
    assert a["ci95"] == list(wilson(2, 3)) and a["instruction"] == "a"
    assert a["mean_length"] == 80 / 3 and a["mean_length_success"] == 15
    assert res["tasks"]["b"]["mean_length_success"] is None
    assert res["average_success"] == pytest.approx((2 / 3 + 0 + 1) / 3) and res["episodes"] == 8
    s1 = res["groups"]["s1"]
    assert (s1["episodes"], s1["successes"], s1["ci95"]) == (7, 2, list(wilson(2, 7)))
    assert s1["average_success"] == pytest.approx(1 / 3) and s1["tasks"] == ["a", "b"]
    assert "groups" not in remote.summarize(episodes)
    with pytest.raises(remote.ClientError, match="no episodes"):
        remote.summarize([])


def test_several_clients_run_at_once_and_one_failure_stops_the_others(tmp_path):
    """`run_clients`: workers in threads, their events all returned (worker 0's "a" only finishes once worker 1's
    "c" has started: they run at once); a failing client stops the one still running (its process gone) and is the
    error raised."""
    client = script(
        tmp_path,
        """
        import json, os, pathlib, sys, time
        name, wait_for, fail = sys.argv[1], sys.argv[2], sys.argv[3] == "1"
        print(json.dumps({"type": "start", "name": name, "pid": os.getpid()}), flush=True)
        pathlib.Path(sys.argv[4], name).touch()
        end = time.monotonic() + 60
        while wait_for != "-" and not pathlib.Path(sys.argv[4], wait_for).exists() and time.monotonic() < end:
            time.sleep(0.05)
        if fail:
            print("the simulator broke", file=sys.stderr)
            sys.exit(3)
        print(json.dumps({"type": "episode", "task": name, "success": wait_for == "-" or time.monotonic() < end}))
        """,
    )
    d = str(tmp_path)
    plan = [[["a", "c", 0, d], ["b", "-", 0, d]], [["c", "a", 0, d]]]
    events = remote.run_clients(sys.executable, client, plan)
    done = {e["task"]: e["success"] for e in events if e["type"] == "episode"}
    assert done == {"a": True, "b": True, "c": True}
    seen = []
    with pytest.raises(remote.ClientError, match="exited with status 3") as e:
        plan = [[["slow", "never", 0, d]], [["bad", "slow", 1, d]]]
        remote.run_clients(sys.executable, client, plan, on_event=seen.append)
    assert "the simulator broke" in str(e.value)
    (slow,) = [x["pid"] for x in seen if x["type"] == "start" and x["name"] == "slow"]
    assert wait_gone(slow)
