#!/usr/bin/env bash
# Build aisle's base container image locally, for machines without a container registry.
#
#   deploy/build-base-image.sh            # build aisle-base:bookworm if needed
#   AISLE_BASE_IMAGE=mybase:1 deploy/build-base-image.sh
#
# What it makes, each step skipped when its result is already there:
#   1. build/base/rootfs-<suite>.tar: a minimal Debian (debootstrap --variant=minbase) with
#      python3, python3-venv and ca-certificates, from the Debian mirror the host's own apt
#      configuration uses (/etc/apt/sources.list, /etc/apt/sources.list.d/*.sources);
#      AISLE_DEBIAN_MIRROR overrides it.
#   2. the image aisle-os:<suite>: that root filesystem, `docker import`ed.
#   3. build/base/wheels/: wheels of aisle's runtime dependencies (pyproject.toml's
#      [project].dependencies, plus setuptools and wheel to build aisle itself), fetched on
#      the host with `pip download`: the build containers never reach a package index.
#   4. the image $AISLE_BASE_IMAGE (default aisle-base:bookworm): aisle-os with a virtual
#      environment in /opt/aisle holding those dependencies, and PIP_NO_INDEX=1 so that
#      images built on it never try to reach an index either.
#
# The base image carries a label with a hash of the dependency list and of this script's
# inputs: when that image exists with the same hash there is nothing to do (exit 0 at once);
# when pyproject.toml's dependencies change, steps 3-4 run again (1-2 stay cached).
# Needs root (debootstrap) on a Debian-like host with docker; installs debootstrap with
# apt-get when it is missing.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/.." && pwd)"
suite="${AISLE_DEBIAN_SUITE:-bookworm}"
image="${AISLE_BASE_IMAGE:-aisle-base:$suite}"
os_image="${AISLE_OS_IMAGE:-aisle-os:$suite}"
work="${AISLE_BASE_BUILD_DIR:-$repo/build/base}"
python="${PYTHON:-python3}"
py_version="3.11" # Debian bookworm's python3; pyproject.toml requires 3.11

say() { printf 'build-base-image: %s\n' "$*" >&2; }
die() {
	say "error: $*"
	exit 1
}

command -v docker >/dev/null || die "docker is not installed"
docker info >/dev/null 2>&1 || die "the docker engine does not answer (is the daemon running?)"

arch="$(uname -m)"
case "$arch" in
x86_64 | aarch64) ;;
*) die "unsupported architecture $arch" ;;
esac
# Bookworm has glibc 2.36: every manylinux tag up to that one fits. Older pips do not expand
# one tag into the ones below it, so list them all.
wheel_platform="manylinux_2_36_$arch"
platforms=()
for minor in $(seq 36 -1 17); do platforms+=(--platform "manylinux_2_${minor}_$arch"); done
platforms+=(--platform "manylinux2014_$arch")

# The runtime dependencies, one per line, straight from pyproject.toml.
requirements="$("$python" - "$repo/pyproject.toml" <<'EOF'
import sys, tomllib
with open(sys.argv[1], "rb") as f:
    project = tomllib.load(f)["project"]
print("\n".join(["setuptools>=68", "wheel", *project["dependencies"]]))
EOF
)"
inputs_hash="$(
	{
		printf '%s\n' "$suite" "$py_version" "$wheel_platform" "$requirements"
		cat "$here/base.Dockerfile"
	} | sha256sum | cut -c1-16
)"

current="$(docker image inspect --format '{{ index .Config.Labels "aisle.base.hash" }}' "$image" 2>/dev/null || true)"
if [[ "$current" == "$inputs_hash" ]]; then
	say "$image is up to date (inputs $inputs_hash): nothing to do"
	exit 0
fi
[[ -n "$current" ]] && say "$image exists but was built from other inputs ($current); rebuilding"

mkdir -p "$work"
started=$SECONDS

# --- 1. the root filesystem ------------------------------------------------------------
# The first deb mirror in the host's apt configuration that serves $suite itself (not
# -security or -updates), in one-line (sources.list) or deb822 (.sources) format.
host_mirror() {
	local f
	for f in /etc/apt/sources.list /etc/apt/sources.list.d/*.list; do
		[[ -r "$f" ]] || continue
		awk -v suite="$suite" '
			$1 == "deb" {
				i = 2
				if ($i ~ /^\[/) { while ($i !~ /\]$/) i++; i++ }
				if ($(i + 1) == suite) { print $i; exit }
			}' "$f"
	done
	for f in /etc/apt/sources.list.d/*.sources; do
		[[ -r "$f" ]] || continue
		awk -v suite="$suite" '
			function flush() {
				if (types ~ /(^| )deb( |$)/ && (" " suites " ") ~ (" " suite " ") && uris != "") {
					split(uris, u, " "); print u[1]; found = 1
				}
				types = ""; uris = ""; suites = ""
			}
			/^[ \t]*$/ { flush(); if (found) exit; next }
			/^#/ { next }
			tolower($1) == "types:" { $1 = ""; types = substr($0, 2) }
			tolower($1) == "uris:" { $1 = ""; uris = substr($0, 2) }
			tolower($1) == "suites:" { $1 = ""; suites = substr($0, 2) }
			END { if (!found) flush() }' "$f"
	done
}

rootfs_tar="$work/rootfs-$suite.tar"
if docker image inspect "$os_image" >/dev/null 2>&1; then
	say "$os_image exists; skipping debootstrap and import"
else
	if [[ ! -s "$rootfs_tar" ]]; then
		[[ "$(id -u)" == 0 ]] || die "debootstrap needs root; run this script as root"
		mirror="${AISLE_DEBIAN_MIRROR:-$(host_mirror | head -n1)}"
		[[ -n "$mirror" ]] || die "no deb mirror for '$suite' in the host's apt configuration; set AISLE_DEBIAN_MIRROR"
		if ! command -v debootstrap >/dev/null; then
			say "installing debootstrap with apt-get"
			apt-get update -qq
			DEBIAN_FRONTEND=noninteractive apt-get install -y -qq debootstrap >/dev/null
		fi
		keyring=()
		[[ -r /usr/share/keyrings/debian-archive-keyring.gpg ]] &&
			keyring=(--keyring=/usr/share/keyrings/debian-archive-keyring.gpg)
		# debootstrap does not read apt's configuration: pass apt's proxy on, if it has one.
		proxy="$(apt-config shell p Acquire::http::Proxy 2>/dev/null | sed -n "s/^p='\(.*\)'$/\1/p")"
		[[ -n "$proxy" ]] && export http_proxy="$proxy"
		rootfs="$work/rootfs-$suite"
		rm -rf "$rootfs"
		say "debootstrap $suite from the host's mirror (a few minutes)"
		debootstrap --variant=minbase "${keyring[@]}" \
			--include=python3,python3-venv,ca-certificates \
			"$suite" "$rootfs" "$mirror" >"$work/debootstrap.log" 2>&1 ||
			die "debootstrap failed; see $work/debootstrap.log"
		# Slim it: no package lists, caches, docs or manuals.
		rm -rf "$rootfs"/var/lib/apt/lists/* "$rootfs"/var/cache/apt/* "$rootfs"/var/log/*.log \
			"$rootfs"/usr/share/doc/* "$rootfs"/usr/share/man/* "$rootfs"/usr/share/info/*
		tar --numeric-owner -C "$rootfs" -cf "$rootfs_tar.tmp" .
		mv "$rootfs_tar.tmp" "$rootfs_tar"
		rm -rf "$rootfs"
	fi
	say "docker import $rootfs_tar as $os_image"
	docker import \
		--change 'ENV LANG=C.UTF-8' \
		--change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
		--change 'CMD ["/bin/bash"]' \
		"$rootfs_tar" "$os_image" >/dev/null
fi

# --- 2. the wheels ---------------------------------------------------------------------
context="$work/context"
mkdir -p "$context/wheels"
printf '%s\n' "$requirements" >"$context/requirements.txt"
say "pip download: aisle's runtime dependencies for cp${py_version/./} $wheel_platform"
# PIP_FIND_LINKS from the environment would let pip pick wheels built for this host only.
PIP_FIND_LINKS="" "$python" -m pip download --quiet --disable-pip-version-check \
	--dest "$context/wheels" --only-binary=:all: \
	--python-version "$py_version" --implementation cp \
	--abi "cp${py_version/./}" --abi abi3 --abi none \
	"${platforms[@]}" -r "$context/requirements.txt"
# Wheels left over from an older requirement set are harmless: pip installs only what
# requirements.txt resolves to.
cp "$here/base.Dockerfile" "$context/Dockerfile"

# --- 3. the base image -----------------------------------------------------------------
say "docker build $image"
previous="$(docker image inspect --format '{{.Id}}' "$image" 2>/dev/null || true)"
docker build --quiet \
	--build-arg "OS_IMAGE=$os_image" \
	--label "aisle.base.hash=$inputs_hash" \
	-t "$image" "$context" >/dev/null
# The image it replaces, unless something still uses it (then `docker image prune` later).
[[ -n "$previous" ]] && docker image rm "$previous" >/dev/null 2>&1 || true
say "built $image (inputs $inputs_hash) in $((SECONDS - started)) s"
say "use it: AISLE_BASE_IMAGE=$image docker compose up -d --build  (or: make compose-up)"
