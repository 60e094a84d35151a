# Sourced by launch/pushq and launch/test: makes sure the system packages and the Rust
# toolchain that pushq builds with are present. Installs with apt-get when run as root;
# otherwise prints the exact command and stops. Each install step prints one line; its
# full output goes to $PUSHQ_INSTALL_LOG, named only when the step fails.

# clang + the slim OpenCV set: the opencv crate's bindings (see .cargo/config.toml).
# fonts-dejavu-core: the font the reproduction's plots are drawn with.
# python3 + python3-venv: the test that runs docs/messages.md's Python client.
# iproute2: `ip netns` and veth pairs for tests/bridge.rs (two hosts in network namespaces).
PUSHQ_APT_PACKAGES=(
  clang
  libopencv-core-dev libopencv-imgproc-dev libopencv-imgcodecs-dev
  libopencv-videoio-dev libopencv-features2d-dev libopencv-highgui-dev
  fonts-dejavu-core
  python3 python3-venv
  iproute2
)

# The iceoryx2 Python package, same version as the Rust crate, for tests/clients.rs; the
# Rerun SDK of pushq-view's rerun crate (its wheel ships the `rerun` viewer), for
# tests/view.rs and the live view; Zenoh's Python API, same version as pushq-bridge's
# zenoh, for python/zenoh_states.py and its test in tests/bridge.rs.
PUSHQ_PYTHON_VENV=target/pyenv
PUSHQ_PYTHON_PACKAGES=(iceoryx2==0.10.0 rerun-sdk==0.36.3 eclipse-zenoh==1.10.2)

# Where the install steps' full output (apt, dpkg, pip) is appended.
PUSHQ_INSTALL_LOG=${PUSHQ_INSTALL_LOG:-target/install.log}

# Runs "$@" as one install step named $1: `pushq: WHAT ... done (N s)` on stderr, the
# command's output appended to $PUSHQ_INSTALL_LOG. A failure ends that line with
# `failed` and adds one naming the exit status, the output's last line and the log.
pushq_step() {
  local what=$1 start=$SECONDS status=0 last
  shift
  mkdir -p "$(dirname "$PUSHQ_INSTALL_LOG")"
  printf '\n== %s: %s\n' "$(date '+%F %T')" "$*" >>"$PUSHQ_INSTALL_LOG"
  printf 'pushq: %s ... ' "$what" >&2
  "$@" </dev/null >>"$PUSHQ_INSTALL_LOG" 2>&1 || status=$?
  if ((status == 0)); then
    echo "done ($((SECONDS - start)) s)" >&2
    return 0
  fi
  echo "failed" >&2
  last=$(grep -v '^[[:space:]]*$' "$PUSHQ_INSTALL_LOG" | tail -n 1)
  echo "pushq: $what: exit status $status (${last}); full output in $PUSHQ_INSTALL_LOG" >&2
  return "$status"
}

# The `pushq-*` programs a launch file runs (bare names of its `program` lines), sorted:
# what ./launch/pushq builds besides the supervisor.
pushq_launch_programs() {
  sed -n 's/^[[:space:]]*program[[:space:]]*=[[:space:]]*"\(pushq-[A-Za-z0-9_-]*\)".*/\1/p' "$1" | sort -u
}

pushq_ensure_python_client() {
  if "$PUSHQ_PYTHON_VENV/bin/python" -c 'import iceoryx2, rerun, zenoh' 2>/dev/null; then
    return
  fi
  pushq_step "python3 -m venv $PUSHQ_PYTHON_VENV (Python client and view tests)" \
    /usr/bin/python3 -m venv "$PUSHQ_PYTHON_VENV"
  pushq_step "pip install ${PUSHQ_PYTHON_PACKAGES[*]}" \
    "$PUSHQ_PYTHON_VENV/bin/pip" install --disable-pip-version-check --progress-bar off \
    "${PUSHQ_PYTHON_PACKAGES[@]}"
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
      pushq_step "apt-get update" env DEBIAN_FRONTEND=noninteractive apt-get update
      pushq_step "apt-get install ${missing[*]} (${#missing[@]} package(s) and their dependencies)" \
        env DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends "${missing[@]}"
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
