#!/usr/bin/env bash
# Dr.Jit's LLVM backend aborts on Debian's libLLVM 14/15
# ("LLVM ERROR: Cannot select ... fminimum"). Check which libLLVM Dr.Jit loads by
# running one kernel in a child process; install libllvm19 with apt if we can.
set -u
PY=${1:-.venv/bin/python}
probe() {
    "$PY" - <<'PYEOF' 2>/dev/null
import drjit as dr
from drjit.llvm import Float
x = dr.minimum(dr.arange(Float, 4), 2.0)
dr.eval(x)
v = dr.detail.llvm_version()
assert v[0] >= 16, v
print("%d.%d.%d" % v)
PYEOF
}
if ver=$(probe); then
    echo "check_llvm: Dr.Jit uses libLLVM $ver"
    exit 0
fi
echo "check_llvm: Dr.Jit's LLVM backend found no usable libLLVM (needs >= 16; Debian's 14/15 abort)."
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "check_llvm: installing libllvm19 with apt-get ..."
    (apt-get install -y -qq libllvm19 >/dev/null 2>&1 || \
     (apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq libllvm19 >/dev/null 2>&1)) || true
    if ver=$(probe); then
        echo "check_llvm: Dr.Jit uses libLLVM $ver"
        exit 0
    fi
fi
cat >&2 <<'MSG'
check_llvm: no usable libLLVM. Install LLVM 16 or newer, e.g. on Debian/Ubuntu:
    sudo apt-get install -y libllvm19
or point Dr.Jit at one with DRJIT_LIBLLVM_PATH=/path/to/libLLVM.so
MSG
exit 1
