"""Errors the `mint` command reports as one clear line (no traceback), and its exit codes.

Every message names the file, key, shape or value that is wrong, so a user can fix the input
without reading our code.

Exit codes of `mint` (what `mint_jax.cli.main` returns; the constants below, and `MintError.exit_code`,
which every subclass inherits):

    code  meaning
    0     success; also a closed output pipe (`mint data inspect ... | head`)
    1     a bug in mint_jax: an unexpected exception, with its traceback (Python's own status)
    2     bad input: a `MintError` (`DataError`, `ConfigError`, and the subclasses the modules define,
          e.g. `CheckpointError`, `TrainError`), as one `mint: error: ...` line; also a command-line
          usage error (argparse: unknown option, missing argument)
    130   interrupted (Ctrl-C / SIGINT, 128 + 2): a training run first checkpoints its last finished step
    143   terminated (SIGTERM, 128 + 15) inside `mint quickstart`: the stage stops (a trainer checkpoints),
          nothing downstream runs, and the next `mint quickstart` resumes it; inside `mint eval libero|metaworld`:
          the simulator client is stopped (`eval/remote.Terminated`, one line)

`MINT_DEBUG=1` re-raises a `MintError` with its traceback instead (status 1).
"""

EXIT_OK = 0
EXIT_BUG = 1
EXIT_INPUT = 2
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143


class MintError(Exception):
    """Base class: a problem with the user's input or configuration, not a bug in mint_jax."""

    exit_code = EXIT_INPUT


class DataError(MintError):
    """A dataset cannot be read or does not match what its layout promises."""

    def __init__(self, message: str, *, path: str | None = None, key: str | None = None, episode: str | None = None):
        parts = []
        if path:
            parts.append(str(path))
        if episode:
            parts.append(f"episode {episode}")
        if key:
            parts.append(f"key '{key}'")
        prefix = ": ".join([", ".join(parts)]) + ": " if parts else ""
        super().__init__(prefix + message)
        self.path, self.key, self.episode = path, key, episode


class ConfigError(MintError):
    """An unknown preset, option value or inconsistent combination of options."""
