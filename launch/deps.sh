# Sourced by launch/pushq and launch/test: makes sure the system packages and the Rust
# toolchain that pushq builds with are present. Installs with apt-get when run as root;
# otherwise prints the exact command and stops.

# clang + the slim OpenCV set: the opencv crate's bindings (see .cargo/config.toml).
# fonts-dejavu-core: the font the reproduction's plots are drawn with.
# python3 + python3-venv: the test that runs docs/messages.md's Python client.
PUSHQ_APT_PACKAGES=(
  clang
  libopencv-core-dev libopencv-imgproc-dev libopencv-imgcodecs-dev
  libopencv-videoio-dev libopencv-features2d-dev libopencv-highgui-dev
  fonts-dejavu-core
  python3 python3-venv
)

# The iceoryx2 Python package, same version as the Rust crate, for tests/clients.rs; the
# Rerun SDK of pushq-view's rerun crate (its wheel ships the `rerun` viewer), for
# tests/view.rs and the live view.
PUSHQ_PYTHON_VENV=target/pyenv
PUSHQ_PYTHON_PACKAGES=(iceoryx2==0.10.0 rerun-sdk==0.36.3)

pushq_ensure_python_client() {
  if "$PUSHQ_PYTHON_VENV/bin/python" -c 'import iceoryx2, rerun' 2>/dev/null; then
    return
  fi
  echo "pushq: creating $PUSHQ_PYTHON_VENV with ${PUSHQ_PYTHON_PACKAGES[*]} (Python client and view tests)" >&2
  /usr/bin/python3 -m venv "$PUSHQ_PYTHON_VENV"
  "$PUSHQ_PYTHON_VENV/bin/pip" install -q --disable-pip-version-check "${PUSHQ_PYTHON_PACKAGES[@]}"
}

pushq_ensure_deps() {
  local missing=()
  local pkg
  for pkg in "${PUSHQ_APT_PACKAGES[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q 'install ok installed'; then
      missing+=("$pkg")
    fi
  done
  if ((${#missing[@]})); then
    local cmd="apt-get update && apt-get install -y --no-install-recommends ${missing[*]}"
    if [[ $(id -u) -eq 0 ]]; then
      echo "pushq: installing system packages: ${missing[*]}" >&2
      DEBIAN_FRONTEND=noninteractive apt-get update -qq >&2
      DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >&2
    else
      echo "pushq: missing system packages; run as root:  sudo sh -c '$cmd'" >&2
      exit 1
    fi
  fi
  if ! command -v cargo >/dev/null 2>&1 && [[ -x "$HOME/.cargo/bin/cargo" ]]; then
    export PATH="$HOME/.cargo/bin:$PATH"
  fi
  if ! command -v cargo >/dev/null 2>&1; then
    echo "pushq: no Rust toolchain (cargo) found; install one with rustup (https://rustup.rs), then rerun" >&2
    exit 1
  fi
}

# Files of pushq's iceoryx2 domains (shared memory, service, node and event files), sorted.
pushq_domain_files() {
  find /dev/shm /tmp/iceoryx2 -name 'pushq.*' 2>/dev/null | sort
}

# Fails with one line naming the domain files that appeared since the listing in file $1
# (written by pushq_domain_files). The domains' 16-byte markers, which iceoryx2 never
# removes, are deleted first: they are the tests' own and would only pile up.
pushq_check_test_leftovers() {
  local new markers left
  new=$(comm -13 "$1" <(pushq_domain_files))
  markers=$(grep '\.global_mgmt$' <<<"$new" || true)
  if [[ -n $markers ]]; then
    xargs -r rm -f <<<"$markers"
  fi
  left=$(grep -v '\.global_mgmt$' <<<"$new" || true)
  if [[ -n $left ]]; then
    local domains
    domains=$(sed 's|.*/pushq\.\([^.]*\)\..*|\1|' <<<"$left" | sort -u | tr '\n' ' ')
    echo "launch/test: the tests left $(wc -l <<<"$left") file(s) of iceoryx2 domain(s) ${domains% } (a test's, or a pipeline started meanwhile): $(tr '\n' ' ' <<<"$left")" >&2
    return 1
  fi
}
