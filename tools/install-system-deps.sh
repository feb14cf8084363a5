#!/usr/bin/env bash
# Debian packages the tests need, idempotent (skips whatever is present; `make system-deps` runs it):
#   can-utils (candump/cansend), qemu-system-x86 + busybox-static + a CAN-capable kernel for tools/vcan-vm,
#   chromium + chromium-driver for the dashboard's browser test.
# The kernel: only vmlinuz and the 9p/virtio/overlay/CAN modules taken out of Debian's linux-image .deb into
# VM_KROOT (default /opt/vcan-kernel; ~12 MB, no initramfs/udev/systemd upgrade, no maintainer scripts run).
# usage: install-system-deps.sh [--vcan-vm-only]     (root, or sudo is used)
set -euo pipefail
KROOT=${VM_KROOT:-/opt/vcan-kernel}
PACKAGES=(can-utils qemu-system-x86 busybox-static)
[ "${1:-}" = --vcan-vm-only ] || PACKAGES+=(chromium chromium-driver)
SUDO=(); [ "$(id -u)" -eq 0 ] || SUDO=(sudo)

missing=()
for pkg in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
have_kernel() {
  compgen -G "$KROOT/boot/vmlinuz-*" >/dev/null && compgen -G "$KROOT/lib/modules/*/kernel/drivers/net/can/vcan.ko*" >/dev/null
}
if [ ${#missing[@]} -eq 0 ] && have_kernel; then
  echo "system deps: all present (${PACKAGES[*]}, kernel in $KROOT)"
  exit 0
fi

"${SUDO[@]}" apt-get update
if [ ${#missing[@]} -gt 0 ]; then
  echo "system deps: installing ${missing[*]}"
  "${SUDO[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends "${missing[@]}"
fi
if ! have_kernel; then
  PKG=$(apt-cache depends linux-image-amd64 | awk '/Depends: linux-image-[0-9]/{print $2; exit}')
  echo "system deps: extracting $PKG into $KROOT"
  TMP=$(mktemp -d); trap 'rm -rf "$TMP"' EXIT
  (cd "$TMP" && apt-get download "$PKG")
  "${SUDO[@]}" mkdir -p "$KROOT"
  dpkg-deb --fsys-tarfile "$TMP"/"$PKG"_*.deb | "${SUDO[@]}" tar -x -C "$KROOT" --wildcards './boot/vmlinuz-*' \
    './lib/modules/*/kernel/fs/9p/*' './lib/modules/*/kernel/fs/netfs/*' './lib/modules/*/kernel/fs/fscache/*' \
    './lib/modules/*/kernel/fs/overlayfs/*' './lib/modules/*/kernel/net/9p/*' './lib/modules/*/kernel/drivers/virtio/*' \
    './lib/modules/*/kernel/net/can/*' './lib/modules/*/kernel/drivers/net/can/*'
  "${SUDO[@]}" chmod -R a+rX "$KROOT"   # vcan-vm.sh reads vmlinuz as a normal user too
fi
