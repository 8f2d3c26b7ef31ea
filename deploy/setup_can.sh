#!/usr/bin/env bash
# Bring up the robot's CAN interfaces (needs root).
#   deploy/setup_can.sh            real buses can0..can4 at 1 Mbit/s (classic CAN)
#   deploy/setup_can.sh --fd       CAN FD, 1 Mbit/s arbitration, 5 Mbit/s data
#   deploy/setup_can.sh --vcan     virtual vcan0..vcan4 on a developer's Linux box
#                                  (then: deploy/run_robot --channel-prefix v ...)
# The bus names and bit rate come from deploy/robots/anymal_b.toml ([can]).
set -euo pipefail
mode=classic
case "${1:-}" in
  --fd) mode=fd ;;
  --vcan) mode=vcan ;;
  "") ;;
  *) echo "usage: $0 [--fd|--vcan]" >&2; exit 2 ;;
esac
buses=(can0 can1 can2 can3 can4)
if [ "$mode" = vcan ]; then
  modprobe vcan || { echo "no vcan module in this kernel" >&2; exit 3; }
  for b in "${buses[@]}"; do
    ip link show "v$b" >/dev/null 2>&1 || ip link add dev "v$b" type vcan
    ip link set "v$b" up
  done
  exit 0
fi
modprobe can_raw || true
for b in "${buses[@]}"; do
  ip link show "$b" >/dev/null 2>&1 || { echo "interface $b missing (adapter unplugged?)" >&2; exit 3; }
  ip link set "$b" down
  if [ "$mode" = fd ]; then
    ip link set "$b" type can bitrate 1000000 dbitrate 5000000 fd on restart-ms 100
  else
    ip link set "$b" type can bitrate 1000000 restart-ms 100
  fi
  ip link set "$b" txqueuelen 1000
  ip link set "$b" up
done
echo "CAN up: ${buses[*]} ($mode); bus-off recovery by the kernel after 100 ms"
