"""Errors the `mint` command reports as one clear line (no traceback).

Every message names the file, key, shape or value that is wrong, so a user can fix the input
without reading our code.
"""


class MintError(Exception):
    """Base class: a problem with the user's input or configuration, not a bug in mint_jax."""


class DataError(MintError):
    """A dataset cannot be read or does not match what its layout promises."""

    def __init__(self, message: str, *, path: str | None = None, key: str | None = None,
                 episode: str | None = None):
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
