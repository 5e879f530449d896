# Runs the suite on a hosted Linux runner with a virtual CAN interface, so the
# socketcan (vcan0) test runs there; it is skipped on machines without vcan.
name: ci

on:
  push:
  pull_request:

jobs:
  test:
    runs-on: ubuntu-latest
    timeout-minutes: 30
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: Set up vcan0 (as python-can's own CI does)
        run: |
          sudo apt-get update
          sudo apt-get install -y linux-modules-extra-$(uname -r) || true
          sudo modprobe vcan
          sudo ip link add dev vcan0 type vcan
          sudo ip link set up vcan0
      - name: Test
        run: make test
