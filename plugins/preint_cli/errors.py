"""The command line's errors: a bad command line (``UsageError``), and one line of text
for any exception, the plugin's own sentence first."""
import re


MARK = "PreintError: "  # how Mitsuba's XML-loader wrapper shows our exception


class UsageError(ValueError):
    """A bad command line, found before any plugin is loaded."""


#: A run of this many characters without a space (a value echoed back) is shortened
LONGEST_RUN = 300
_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f]")
_RUN = re.compile(r"\S{%d,}" % (LONGEST_RUN + 1))


def one_line(text):
    """``text`` safe to print as one line on a terminal: control characters (newlines,
    escape sequences) written as escapes, and a run of more than LONGEST_RUN characters
    without a space (a 100 000-character preset name) shortened, saying by how much."""
    text = _CONTROL.sub(lambda m: {"\n": "\\n", "\t": "\\t", "\r": "\\r"}.get(m.group(), f"\\x{ord(m.group()):02x}"),
                        str(text))
    keep = LONGEST_RUN - 60
    return _RUN.sub(lambda m: f"{m.group()[:keep]}...({len(m.group()) - keep} more characters)", text)


def plugin_message(exc):
    """The plugin's own sentence from inside Mitsuba's XML-loader wrapper, if there is one."""
    text = str(exc)
    i = text.rfind(MARK)
    if i < 0:
        return None
    return text[i + len(MARK):].splitlines()[0].strip()


def _mitsuba_text(text):
    """One line from a Mitsuba message: no ``[parser.cpp:N]`` tag, the list lines that name
    the culprit (``Found 1 unreferenced property ...:\n  - float "shade": 1``) kept, and
    for a wrapped Python traceback its final ``Type: message`` line."""
    lines = [ln.rstrip() for ln in text.strip().splitlines() if ln.strip()]
    if not lines:
        return ""
    strip = lambda ln: re.sub(r"^\[[\w.]+:\d+\]\s*", "", ln.strip())
    head = strip(lines[0])
    if "Traceback (most recent call last)" in text:
        head = head.split("Traceback (most recent call last)")[0].rstrip(": ")
        tail = next((ln.strip() for ln in reversed(lines) if not ln.startswith(" ")
                     and not ln.startswith("Traceback")), "")
        return f"{head}: {tail}" if head and tail else (tail or head)
    items = [ln.strip()[2:] for ln in lines[1:] if ln.strip().startswith("- ")]
    if head.endswith(":") and items:
        head = f"{head} {'; '.join(items[:5])}{' ...' if len(items) > 5 else ''}"
    return head


def error_message(exc):
    """Our own sentence: from the exception, its causes (mi.render chains them) or
    the text of Mitsuba's XML-loader wrapper; else Mitsuba's own message, one line,
    with the part that names the culprit."""
    e, seen = exc, set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, UsageError) or type(e).__name__ == "PreintError":
            return str(e).strip() or type(e).__name__        # one line by design: a newline is the user's
        if plugin_message(e):
            return plugin_message(e)
        e = e.__cause__ or e.__context__
    # no message of ours: the innermost exception that says something else than "see above"
    e, chain = exc, []
    while e is not None and len(chain) < 16:
        chain.append(e)
        e = e.__cause__ or e.__context__
    for e in reversed(chain):
        text = _mitsuba_text(str(e))
        if text and "(see above)" not in text:
            return text if isinstance(e, RuntimeError) or ":" in text else f"{type(e).__name__}: {text}"
    return type(exc).__name__
