#!/bin/bash
# One-time setup (root or sudo): qemu, busybox, can-utils and a CAN-capable kernel in VM_KROOT (~100 MB on disk).
# In this project the logic lives in tools/install-system-deps.sh (also used by `make system-deps`).
exec bash "$(dirname "$0")/../install-system-deps.sh" --vcan-vm-only
