"""The one exception type the project raises for bad input."""


class PreintError(ValueError):
    """Bad input: a message that names the property or file at fault.

    Mitsuba's XML loader wraps exceptions raised in plugin constructors in its
    own text; the CLI digs this class's message back out (see ``preint_cli``).
    """

    MARK = "PreintError: "
