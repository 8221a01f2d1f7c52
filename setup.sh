#!/usr/bin/env bash
# Set lumo up on a fresh machine: a libLLVM that works with Dr.Jit 1.5 (19 or newer;
# 15 and 16 abort the process on its first kernel), a virtual environment in .venv,
# and lumo with its test dependencies, installed editable.
set -euo pipefail
cd "$(dirname "$0")"

have_llvm() {
    ldconfig -p 2>/dev/null | grep -qE 'libLLVM(-(19|[2-9][0-9])|\.so\.(19|[2-9][0-9]))'
}

if [[ "$(uname -s)" == Linux ]] && ! have_llvm && [[ -z "${DRJIT_LIBLLVM_PATH:-}" ]]; then
    if command -v apt-get >/dev/null; then
        echo "setup: installing libllvm19 (Dr.Jit's CPU backend needs LLVM >= 19 here)"
        sudo=""
        [[ "$(id -u)" == 0 ]] || sudo="sudo"
        $sudo apt-get update -qq
        $sudo apt-get install -y -qq libllvm19 >/dev/null
    else
        echo "setup: install LLVM 19 or newer with your package manager," \
             "or set DRJIT_LIBLLVM_PATH to its libLLVM.so" >&2
        exit 1
    fi
fi

python="${PYTHON:-python3}"
if [[ ! -x .venv/bin/python ]]; then
    "$python" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -e ".[test]"
echo "setup: done (.venv/bin/lumo, .venv/bin/python -m pytest)"
