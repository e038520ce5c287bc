// An emulated RP2040 (rp2040js) running a UF2 image, driven over stdin/stdout on its own clock.
//
//   node chip.mjs --uf2 firmware.uf2 [--fs littlefs.img] [--bootrom bootrom-b1.bin]
//                 [--input 15=1 ...] [--watchdog reset|report] [--seed N]
//
// Time only moves when a `run` command says so: the core is stepped here (cycles x 8 ns at
// 125 MHz) and, while it sleeps (WFI/WFE), the clock jumps to the next alarm, so chip time is
// fully deterministic and independent of the host's speed. host/chip/driver.py is the client.
//
// Protocol: one JSON object per line each way. Every request {"cmd": NAME, ...} gets exactly
// one answer, {"ok": true, ...} or {"ok": false, "error": "..."}; bytes travel as base64;
// times are chip nanoseconds since power-on (monotonic across watchdog resets).
//
//   run      {until_ns}        step until chip time >= until_ns; returns t_ns, usb (device ->
//                              host bytes), usb_chunks [[t_ns, n]], pwm [[t_ns, gpio, duty]]
//                              (duty changes, as latched by the slice), levels [[t_ns, gpio,
//                              0|1]] (SIO output changes), events [[t_ns, what, detail]]
//   write    {data}            queue host -> device bytes on the USB CDC (no size limit)
//   pins     {gpios}           per GPIO: function, duty, level, input, the slice's registers
//   gpio_in  {gpio, value}     drive an input pin (rp2040js models no pad pull-ups)
//   adc      {channel, value}  the 12-bit value an ADC channel (0-3: GP26-29, 4: temp) reads
//   mem      {addr, count}     32-bit words read through the bus (a read may have side effects)
//   status   {}                t_ns, usb connection, queued bytes, halted, resets
//   quit     {}                answer, then exit

import { readFileSync } from 'node:fs';
import { createInterface } from 'node:readline';
import { Simulator, USBCDC } from 'rp2040js';

const FLASH_BASE = 0x10000000;
const FS_OFFSET = 0xa0000; // MicroPython rp2 (RPI_PICO): 2 MB flash less 1408 KB of LittleFS
const FUNC_PWM = 4;
const FUNC_SIO = 5;
const CSR_EN = 1 << 0;
const CSR_PH_CORRECT = 1 << 1;
const CSR_A_INV = 1 << 2;
const CSR_B_INV = 1 << 3;
const WATCHDOG_BASE = 0x40058;
const WATCHDOG_LOAD = 0x04;
const WATCHDOG_TIMER = 1; // REASON: the countdown expired (2: forced through CTRL.TRIGGER)
// PADS_BANK0 GPIOn reset value (RP2040 datasheet 2.19.6.3): input enabled, pull-down,
// Schmitt trigger, 4 mA. rp2040js starts without IE, so an unconfigured pin reads low.
const PAD_RESET = 0x56;
const ROSC_BASE = 0x40060;
const ROSC_RANDOMBIT = 0x1c;
const UF2_MAGIC = [0x0a324655, 0x9e5d5157, 0x0ab16f30];
const UF2_NOT_MAIN_FLASH = 0x1;

function parseArgs(argv) {
  const opts = { uf2: null, fs: null, bootrom: null, inputs: {}, watchdog: 'reset', seed: 1 };
  for (let i = 0; i < argv.length; i++) {
    const flag = argv[i];
    const value = argv[++i];
    if (value === undefined) throw new Error(`${flag} needs a value`);
    if (flag === '--uf2') opts.uf2 = value;
    else if (flag === '--fs') opts.fs = value;
    else if (flag === '--bootrom') opts.bootrom = value;
    else if (flag === '--input') {
      const [pin, level] = value.split('=');
      opts.inputs[Number(pin)] = level === '1';
    } else if (flag === '--seed') {
      opts.seed = Number(value) >>> 0 || 1;
    } else if (flag === '--watchdog') {
      if (value !== 'reset' && value !== 'report') throw new Error(`--watchdog ${value}`);
      opts.watchdog = value;
    } else throw new Error(`unknown option ${flag}`);
  }
  if (!opts.uf2) throw new Error('--uf2 is required');
  if (!opts.bootrom) opts.bootrom = new URL('./bootrom-b1.bin', import.meta.url);
  return opts;
}

/** The UF2 blocks' payloads as [flash offset, bytes]; throws on a malformed file. */
function uf2Blocks(data) {
  if (data.length % 512 !== 0) throw new Error(`UF2 size ${data.length} is not a multiple of 512`);
  const view = new DataView(data.buffer, data.byteOffset, data.byteLength);
  const blocks = [];
  for (let at = 0; at < data.length; at += 512) {
    const magic = [view.getUint32(at, true), view.getUint32(at + 4, true)];
    const end = view.getUint32(at + 508, true);
    if (magic[0] !== UF2_MAGIC[0] || magic[1] !== UF2_MAGIC[1] || end !== UF2_MAGIC[2]) {
      throw new Error(`UF2 block at byte ${at}: bad magic`);
    }
    const flags = view.getUint32(at + 8, true);
    const addr = view.getUint32(at + 12, true);
    const size = view.getUint32(at + 16, true);
    if (flags & UF2_NOT_MAIN_FLASH) continue;
    if (size > 476 || addr < FLASH_BASE) throw new Error(`UF2 block at byte ${at}: bad address`);
    blocks.push([addr - FLASH_BASE, data.subarray(at + 32, at + 32 + size)]);
  }
  return blocks;
}

const opts = parseArgs(process.argv.slice(2));
const bootrom = readFileSync(opts.bootrom);
const flashImage = new Uint8Array(16 * 1024 * 1024).fill(0xff);
for (const [offset, payload] of uf2Blocks(readFileSync(opts.uf2))) flashImage.set(payload, offset);
if (opts.fs) flashImage.set(readFileSync(opts.fs), FS_OFFSET);

// What a run collects; emptied by each `run` answer.
let usbOut = [];
let usbChunks = [];
let pwmChanges = [];
let levelChanges = [];
let events = [];

// Host -> device bytes not yet in rp2040js's 512-byte FIFO.
let txQueue = [];
let txHead = 0;

let sim;
let chip;
let cdc;
let epochNs = 0; // chip time at the current boot (a watchdog reset restarts the chip's clock)
let connected = false;
let halted = false;
let resets = 0;
const inputLevels = { ...opts.inputs };
const adcValues = [0, 0, 0, 0, 0];
let lastDuty = new Float64Array(30); // as last reported (across resets)
let lastLevel = new Uint8Array(30);

const nowNs = () => epochNs + sim.clock.nanos;

// ROSC.RANDOMBIT, where MicroPython's os.urandom and random seed come from: rp2040js leaves
// ROSC unmodelled (every read 0xffffffff), so every boot would draw the same "random"
// bytes. A xorshift32 seeded by --seed instead: other bytes on each boot, the same run again.
let rngState = opts.seed;
function randomBit() {
  rngState ^= rngState << 13;
  rngState ^= rngState >>> 17;
  rngState ^= rngState << 5;
  rngState >>>= 0;
  return rngState & 1;
}

// rp2040js's warnings (unmodelled registers: flash programming, QSPI pads...) go to stderr,
// each distinct message once: the driver's stderr tail is what a ChipError shows.
const logged = new Set();
function logOnce(name, message) {
  const line = `${name}: ${message}`;
  if (logged.has(line) || logged.size > 1000) return;
  logged.add(line);
  process.stderr.write(`rp2040js ${line} (at ${(nowNs() / 1e6).toFixed(3)} ms)\n`);
}

/** Fraction of time the pin is high: its PWM duty, or 0/1 as the output level. */
function duty(gpio) {
  const pin = chip.gpio[gpio];
  if (pin.functionSelect === FUNC_PWM) {
    const ch = chip.pwm.channels[(gpio >> 1) & 7];
    if (!(ch.csr & CSR_EN)) return pin.outputValue ? 1 : 0; // a stopped slice holds its level
    const b = gpio & 1;
    const top = ch.timer.top; // the latched (active) TOP and CC, as the counter uses them
    const cc = b ? ch.alarmB.target : ch.alarmA.target;
    let d = Math.min(cc, top + 1) / (top + 1);
    if (ch.csr & (b ? CSR_B_INV : CSR_A_INV)) d = 1 - d;
    return d;
  }
  return pin.outputEnable && pin.outputValue ? 1 : 0;
}

const ALL_GPIOS = [...Array(30).keys()];
// The GPIOs a PWM slice drives: 2n and 2n+1, and 2n+16, 2n+17 (slices 0-6).
const SLICE_GPIOS = [...Array(8).keys()].map((n) => ALL_GPIOS.filter((g) => ((g >> 1) & 7) === n));

function recordDuties(gpios = ALL_GPIOS) {
  const t = nowNs();
  for (const g of gpios) {
    const d = duty(g);
    if (d !== lastDuty[g]) {
      lastDuty[g] = d;
      pwmChanges.push([t, g, d]);
    }
  }
}

/** Move queued host bytes into the CDC FIFO; complete an OUT transfer the device armed. */
function topUpUsb() {
  if (!cdc) return;
  const fifo = cdc.txFIFO;
  while (txHead < txQueue.length && !fifo.full) fifo.push(txQueue[txHead++]);
  if (txHead === txQueue.length && txHead) {
    txQueue = [];
    txHead = 0;
  }
  if (cdc.pendingReadSize != null && !fifo.empty) {
    const size = cdc.pendingReadSize;
    cdc.pendingReadSize = null;
    cdc.completeRead(size);
  }
}

function boot() {
  sim = new Simulator();
  chip = sim.rp2040;
  chip.logger = { debug() {}, info() {}, warn: logOnce, error: logOnce }; // stdout is the protocol
  chip.loadBootrom(new Uint32Array(bootrom.buffer, bootrom.byteOffset, bootrom.byteLength / 4));
  chip.flash.set(flashImage);
  for (const pin of chip.gpio) pin.padValue = PAD_RESET;
  for (const [pin, level] of Object.entries(inputLevels)) chip.gpio[pin].setInputValue(level);
  adcValues.forEach((v, i) => (chip.adc.channelValues[i] = v));
  chip.onBreak = (code) => {
    halted = true;
    events.push([nowNs(), 'halt', `breakpoint ${code} at pc 0x${chip.core.PC.toString(16)}`]);
  };

  const rosc = chip.peripherals[ROSC_BASE];
  const roscRead = rosc.readUint32.bind(rosc);
  rosc.readUint32 = (offset) => (offset === ROSC_RANDOMBIT ? randomBit() : roscRead(offset));

  const watchdog = chip.peripherals[WATCHDOG_BASE];
  watchdog.onWatchdogTrigger = () => {
    events.push([nowNs(), 'watchdog', watchdog.reason === WATCHDOG_TIMER ? 'timer' : 'force']);
    // rp2040js re-arms the expired countdown 0 ns later, for ever: stop it until the next
    // LOAD (a feed) or CTRL write re-arms it.
    watchdog.alarm.enable = false;
    if (opts.watchdog === 'reset') {
      pendingReset = { reason: watchdog.reason, scratch: [...watchdog.scratchData] };
    }
  };
  const watchdogWrite = watchdog.writeUint32.bind(watchdog);
  watchdog.writeUint32 = (offset, value) => {
    watchdogWrite(offset, value);
    if (offset === WATCHDOG_LOAD && watchdog.enable && watchdog.tickEnable) {
      watchdog.alarm.enable = true;
    }
  };

  // PWM: a duty changes when a slice latches CC/TOP (at its wrap, or when enabled) or when
  // CSR or a GPIO's function changes.
  for (const ch of chip.pwm.channels) {
    const latch = ch.updateDoubleBuffered.bind(ch);
    const gpios = SLICE_GPIOS[ch.index];
    ch.updateDoubleBuffered = () => {
      latch();
      recordDuties(gpios);
    };
  }
  const pwmWrite = chip.pwm.writeUint32.bind(chip.pwm);
  chip.pwm.writeUint32 = (offset, value) => {
    pwmWrite(offset, value);
    recordDuties();
  };
  const io = chip.peripherals[0x40014];
  const ioWrite = io.writeUint32.bind(io);
  io.writeUint32 = (offset, value) => {
    ioWrite(offset, value);
    recordDuties();
  };
  chip.gpio.forEach((pin, g) =>
    pin.addListener(() => {
      if (pin.functionSelect !== FUNC_SIO) return;
      const level = pin.outputEnable && pin.outputValue ? 1 : 0;
      if (level === lastLevel[g]) return;
      lastLevel[g] = level;
      levelChanges.push([nowNs(), g, level]);
      recordDuties([g]);
    }),
  );

  cdc = new USBCDC(chip.usbCtrl);
  connected = false;
  cdc.onDeviceConnected = () => {
    connected = true; // USBCDC has just sent SET_CONTROL_LINE_STATE with DTR and RTS
    events.push([nowNs(), 'usb', 'connected']);
    topUpUsb();
  };
  cdc.onSerialData = (buffer) => {
    usbOut.push(Buffer.from(buffer));
    usbChunks.push([nowNs(), buffer.length]);
  };
  const endpointRead = chip.usbCtrl.onEndpointRead;
  chip.usbCtrl.onEndpointRead = (endpoint, size) => {
    topUpUsb();
    endpointRead(endpoint, size);
  };

  chip.core.PC = FLASH_BASE;
}

let pendingReset = null;

/** A watchdog reset: a new chip, same flash, scratch registers and reason kept; USB re-enumerates. */
function resetChip() {
  const { reason, scratch } = pendingReset;
  pendingReset = null;
  epochNs = nowNs();
  resets++;
  txQueue = []; // the host's bytes in flight are lost with the USB device
  txHead = 0;
  halted = false;
  if (connected) events.push([epochNs, 'usb', 'disconnected']);
  boot();
  // Every output of the new chip is off: report what changes from the old one's.
  lastLevel.forEach((level, g) => {
    if (level) levelChanges.push([epochNs, g, (lastLevel[g] = 0)]);
  });
  recordDuties();
  const watchdog = chip.peripherals[WATCHDOG_BASE];
  watchdog.scratchData.set(scratch);
  watchdog.reason = reason;
  events.push([epochNs, 'reset', reason === WATCHDOG_TIMER ? 'watchdog timer' : 'watchdog force']);
}

// The profile (bench/rp2040_profile.py): instructions executed at each PC, while on.
let profile = null;
let profileWatch = -1;

function run(untilNs) {
  const end = untilNs - epochNs;
  let clock = sim.clock;
  let core = chip.core;
  while (clock.nanos < end) {
    if (pendingReset) {
      resetChip();
      return run(untilNs);
    }
    if (halted) {
      clock.tick(end - clock.nanos);
      break;
    }
    if (core.waiting) {
      // Sleeping: jump to the next alarm (a timer, PWM wrap, USB transfer), not past the end.
      const next = clock.nextAlarm ? clock.nanosToNextAlarm : Infinity;
      clock.tick(Math.min(next, end - clock.nanos));
    } else {
      if (profile) {
        const pc = core.PC;
        // a watched address counts its callers (LR) instead
        const key = pc === profileWatch ? -(core.LR >>> 0) : pc;
        profile.set(key, (profile.get(key) ?? 0) + 1);
      }
      clock.tick(core.executeInstruction() * 8);
    }
  }
  if (pendingReset) resetChip();
}

function takeRunResult() {
  const result = {
    t_ns: nowNs(),
    usb: Buffer.concat(usbOut).toString('base64'),
    usb_chunks: usbChunks,
    pwm: pwmChanges,
    levels: levelChanges,
    events,
  };
  usbOut = [];
  usbChunks = [];
  pwmChanges = [];
  levelChanges = [];
  events = [];
  return result;
}

function pinInfo(g) {
  const pin = chip.gpio[g];
  const ch = chip.pwm.channels[(g >> 1) & 7];
  const func = pin.functionSelect;
  const slice = (g >> 1) & 7;
  return {
    gpio: g,
    function: func,
    duty: duty(g),
    level: pin.outputEnable ? (pin.outputValue ? 1 : 0) : null,
    input: pin.inputValue ? 1 : 0,
    pwm:
      func === FUNC_PWM
        ? {
            slice,
            channel: g & 1 ? 'B' : 'A',
            enabled: !!(ch.csr & CSR_EN),
            phase_correct: !!(ch.csr & CSR_PH_CORRECT),
            csr: ch.csr,
            div: ch.div,
            cc: ch.cc,
            top: ch.top,
            compare: g & 1 ? ch.cc >>> 16 : ch.cc & 0xffff,
          }
        : null,
  };
}

const handlers = {
  run(req) {
    if (!Number.isFinite(req.until_ns)) throw new Error('run needs until_ns');
    run(req.until_ns);
    return takeRunResult();
  },
  write(req) {
    const data = Buffer.from(req.data ?? '', 'base64');
    for (const byte of data) txQueue.push(byte);
    topUpUsb();
    return { queued: txQueue.length - txHead };
  },
  pins(req) {
    const gpios = req.gpios ?? [...Array(30).keys()];
    return { t_ns: nowNs(), pins: gpios.map((g) => pinInfo(checkGpio(g))) };
  },
  gpio_in(req) {
    const g = checkGpio(req.gpio);
    inputLevels[g] = !!req.value;
    chip.gpio[g].setInputValue(!!req.value);
    return {};
  },
  adc(req) {
    const channel = req.channel;
    if (!Number.isInteger(channel) || channel < 0 || channel > 4) {
      throw new Error(`ADC channel ${channel} is not 0..4`);
    }
    if (!Number.isInteger(req.value) || req.value < 0 || req.value > 4095) {
      throw new Error(`ADC value ${req.value} is not 0..4095 (12 bits)`);
    }
    adcValues[channel] = req.value;
    chip.adc.channelValues[channel] = req.value;
    return {};
  },
  mem(req) {
    const count = req.count ?? 1;
    const words = [];
    for (let i = 0; i < count; i++) words.push(chip.readUint32(req.addr + 4 * i) >>> 0);
    return { words };
  },
  status() {
    return {
      t_ns: nowNs(),
      connected,
      queued: txQueue.length - txHead + cdc.txFIFO.itemCount,
      halted,
      resets,
      pc: chip.core.PC,
    };
  },
  profile(req) {
    // {on: true} starts a count of the instructions executed at each PC; {on: false}
    // stops it and returns [[pc, count], ...]
    const counts = profile ? [...profile.entries()] : [];
    profile = req.on ? new Map() : null;
    profileWatch = Number.isInteger(req.watch) ? req.watch : -1;
    return { counts };
  },
  quit() {
    setImmediate(() => process.exit(0));
    return {};
  },
};

function checkGpio(g) {
  if (!Number.isInteger(g) || g < 0 || g > 29) throw new Error(`GPIO ${g} is not 0..29`);
  return g;
}

boot();
process.stdout.write(JSON.stringify({ ok: true, ready: true, t_ns: 0 }) + '\n');

const lines = createInterface({ input: process.stdin, crlfDelay: Infinity });
lines.on('line', (line) => {
  let answer;
  try {
    const req = JSON.parse(line);
    const handler = handlers[req.cmd];
    if (!handler) throw new Error(`unknown command ${JSON.stringify(req.cmd)}`);
    answer = { ok: true, ...handler(req) };
  } catch (err) {
    answer = { ok: false, error: String(err && err.message ? err.message : err) };
  }
  process.stdout.write(JSON.stringify(answer) + '\n');
});
lines.on('close', () => process.exit(0));
