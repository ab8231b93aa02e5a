# Shared by scripts/vcan-vm and scripts/systemd-vm (sourced, not run): installing the VM tools, Debian's
# kernel, and installer output that shows only when a step fails. Set `vm_name` (for messages) first.
# Docs: docs/VCAN.md, docs/SERVICE.md §12.

vm_venv=${VCAN_VM_VENV:-/opt/cranegw-vm-venv}
virtme_ng_version=1.42

vm_log() { echo "$vm_name: $*" >&2; }

# Installer chatter stays out of the test output unless the step fails.
quietly() {
    local out
    out=$(mktemp /tmp/"$vm_name"-install.XXXXXX)
    if ! "$@" >"$out" 2>&1; then
        cat "$out" >&2
        rm -f "$out"
        vm_log "failed: $*"
        exit 1
    fi
    rm -f "$out"
}

newest_kernel() {
    # Debian's kernels only: the guest needs their modules (vcan, 9p, virtio) under /lib/modules.
    local k
    k=$(ls /boot/vmlinuz-*-amd64 2>/dev/null | sort -V | tail -n 1) || true
    [[ -n $k && -d /lib/modules/${k#/boot/vmlinuz-}/kernel ]] && echo "$k"
}

# install_vm_tools [COMMAND:PACKAGE ...]: qemu, a Debian kernel, busybox and virtme-ng, and each PACKAGE
# whose COMMAND is missing (needs root).
install_vm_tools() {
    local pkgs=() pair
    command -v qemu-system-x86_64 >/dev/null || pkgs+=(qemu-system-x86)
    [[ -n $(newest_kernel) ]] || pkgs+=(linux-image-amd64)
    command -v busybox >/dev/null || pkgs+=(busybox-static)   # virtme-ng builds its initramfs with it
    for pair in "$@"; do
        command -v "${pair%%:*}" >/dev/null || pkgs+=("${pair#*:}")
    done
    if [[ ${#pkgs[@]} -gt 0 ]]; then
        vm_log "installing ${pkgs[*]} (apt-get)"
        quietly env DEBIAN_FRONTEND=noninteractive apt-get update -qq
        quietly env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${pkgs[@]}"
    fi
    if [[ ! -x $vm_venv/bin/vng ]]; then
        vm_log "installing virtme-ng $virtme_ng_version into $vm_venv (pip)"
        quietly python3 -m venv "$vm_venv"
        quietly "$vm_venv/bin/pip" install -q "virtme-ng==$virtme_ng_version"
    fi
}
