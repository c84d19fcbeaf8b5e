#!/bin/sh
# What the tests run for real that the Rust toolchain does not bring: Debian's Chromium and
# its ChromeDriver (the dashboard's browser test) and etcd (ownership on a consensus store,
# tests/tests/ownership.rs). Installs them where they are missing (as root, or through
# sudo); does nothing otherwise.
set -eu
missing=""
if [ ! -x /usr/bin/chromium ] || [ ! -x /usr/bin/chromedriver ]; then
  missing="chromium chromium-driver"
fi
if ! command -v etcd >/dev/null 2>&1; then
  missing="$missing etcd-server"
fi
if [ -z "$missing" ]; then
  exit 0
fi
echo "installing Debian's $missing for the tests"
as_root=""
if [ "$(id -u)" != 0 ]; then
  as_root="sudo"
fi
$as_root apt-get update -qq
# etcd-server's package starts a member on 2379 where systemd runs; the tests start their
# own on free ports, and that one is stopped so that it holds nothing.
DEBIAN_FRONTEND=noninteractive $as_root apt-get install -y -qq $missing
if command -v systemctl >/dev/null 2>&1; then
  $as_root systemctl disable --now etcd >/dev/null 2>&1 || true
fi
