#!/usr/bin/env bash
# Cargo runner: boots ELF under QEMU with semihosting, UART0 on a Unix socket
# ($CEUSP_UART_SOCKET, default: none → UART disconnected), decodes defmt with defmt-print.
# `timeout` turns a hang into a failure.
set -euo pipefail
elf="$1"; shift
serial=(-serial null)
if [ -n "${CEUSP_UART_SOCKET:-}" ]; then
  serial=(-chardev "socket,id=uart0,path=$CEUSP_UART_SOCKET,server=on,wait=on" -serial chardev:uart0)
fi
timeout "${CEUSP_QEMU_TIMEOUT:-120}" qemu-system-arm -machine mps2-an386 -cpu cortex-m4 \
  -nographic -monitor none -icount shift=0 "${serial[@]}" \
  -semihosting-config enable=on,target=native -kernel "$elf" "$@" \
  | defmt-print -e "$elf"
