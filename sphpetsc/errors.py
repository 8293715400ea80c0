"""The one error a user can cause: a scene, option or request the solver cannot accept.  The
command line turns it into one line on stderr naming the offending key, and exit code 2."""


class SceneError(ValueError):
    """A scene or option the solver cannot accept; the message names the key."""
