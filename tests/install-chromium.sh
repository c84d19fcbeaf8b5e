#!/bin/sh
# The dashboard's test drives a real browser: Debian's Chromium and its ChromeDriver.
# Installs both where they are missing (as root, or through sudo); does nothing otherwise.
set -eu
if [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; then
  exit 0
fi
echo "installing Debian's chromium and chromium-driver for the dashboard's browser test"
as_root=""
if [ "$(id -u)" != 0 ]; then
  as_root="sudo"
fi
$as_root apt-get update -qq
DEBIAN_FRONTEND=noninteractive $as_root apt-get install -y -qq chromium chromium-driver
