#!/bin/bash
# The viewer's browser tests drive Debian's Chromium through Playwright (Playwright's own
# browser download is not reachable here).  As root with apt, install it; otherwise say why
# the browser tests will skip.
if command -v chromium >/dev/null 2>&1; then
    exit 0
fi
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "check_chromium: installing Debian's chromium for the viewer's browser tests"
    (apt-get install -y -q chromium >/tmp/check_chromium.log 2>&1 || \
        (apt-get update -q >/dev/null 2>&1 && apt-get install -y -q chromium >/tmp/check_chromium.log 2>&1)) \
        || echo "check_chromium: apt-get could not install chromium (see /tmp/check_chromium.log); the browser tests skip"
else
    echo "check_chromium: no chromium and not root with apt-get; the viewer's browser tests skip"
fi
exit 0
