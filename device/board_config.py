"""Hardware of the board: pins, link, watchdog. Edit this file for another board.

The default is a Raspberry Pi Pico (RP2040) driving the 4 pumps and 4 valves
of the pneumatic board through logic-level MOSFETs. Nothing rig-specific
(gains, limits, channel map) lives here: that comes from the host's CONFIG.
"""

BOARD_NAME = "rp2-pico"

# Channel i = pump PUMP_PINS[i] + valve VALVE_PINS[i] on the same actuator chamber.
PUMP_PINS = (2, 3, 4, 5)
VALVE_PINS = (6, 7, 8, 9)
PWM_FREQ_HZ = 1000

# False: normally-open vent valves, so an unpowered valve vents (fail-safe
# plumbing) and holding pressure means energising it. True: an energised valve vents.
VALVE_ENERGISED_VENTS = False
# True only with energised-to-vent valves AND a vent path that needs no power (a
# normally-open relief valve on every chamber): the firmware refuses ARM otherwise.
VENT_PATH = False

# Optional pressure sensors: ADC pin per channel (None = no sensor), and the
# linear calibration kPa = (read_u16 - PRESSURE_OFFSET) * PRESSURE_KPA_PER_COUNT.
PRESSURE_ADC_PINS = (None, None, None, None)
PRESSURE_OFFSET = 0
PRESSURE_KPA_PER_COUNT = 0.001

# The host link: "usb" = the USB serial REPL line (sys.stdin/sys.stdout), or
# "uart" with the settings below.
LINK = "usb"
UART_ID = 0
UART_BAUD = 921600
UART_TX_PIN = 0
UART_RX_PIN = 1

# Ceilings no host can raise: CONFIG and OPEN_LOOP beyond them are refused
# (ABOVE_CEILING), and HELLO_REPLY reports them so a host checks its rig first. They
# bound what a host's mistake can do to a child's arm; raise one only on the board.
MAX_TIMEOUT_MS = 250  # stale data -> safe within this (at most 254: STREAM.meas_age)
LOOP_HZ_RANGE = (10, 200)  # CONFIG.loop_hz
OPEN_LOOP_MAX_DUTY_PCT = 80.0  # OPEN_LOOP pump duty
OPEN_LOOP_MAX_MS = 10000  # OPEN_LOOP duration and CONFIG.open_loop_max_ms
# Per joint (shoulder, elbow): [floor of angle_min, ceiling of angle_max], radians, and
# the largest measurement margin beyond them; a measurement past both is a fault.
ANGLE_RANGE_RAD = ((-0.2, 1.8), (-0.2, 1.8))
MAX_MARGIN_RAD = (0.4, 0.4)
MAX_PRESSURE_CAP_KPA = 50.0  # the paper's board limit (Sec. IV-A)

# Hardware watchdog: a hung interpreter resets the board, which boots safe. It is fed
# once per tick, so the window must hold the slowest loop period (CONFIG's 10 Hz:
# 100 ms) plus one iteration's worst, from the chip (bench/bench_rp2040.py, on the
# emulated RP2040, times 1.92 for a real one): a period's work of at most 1.9 ms
# (3.6 ms) and a full GC pass with the firmware live (22.5 ms: 43 ms), which the loop's
# locked heap never starts but a command's decode may. 100 + 3.6 + 43 = 147 ms: 200 ms
# keeps that with margin and is the data bound: a hung interpreter holds the outputs
# no longer than stale data would.
WDT_TIMEOUT_MS = 200
# Registers that survive a watchdog reset but not power-on (the RP2040's watchdog
# SCRATCH0, then SCRATCH1): the reset marker and the carried faults. None = no such
# registers, then every watchdog reset counts as unexpected.
WDT_SCRATCH_ADDR = 0x4005800C

# Hold this pin low at reset to skip the firmware and stay in the REPL (None = no pin).
REPL_PIN = 15

# Status LED (None = none).
LED_PIN = 25
