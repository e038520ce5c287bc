// Run a MicroPython script under MicroPython's own WebAssembly port, in Node.
//
// Repository folders given with --dir are copied into the interpreter's in-memory
// filesystem under /repo (so `--dir protocol` makes `import protocol.codec` work,
// and `--path /repo/device` makes `import pd` work as it does on a flashed board).
// The script's stdout and stderr are passed through; an uncaught exception prints
// MicroPython's traceback on stderr and exits 1.
//
//   node tools/micropython/run.mjs --root . --dir protocol --dir device check.py
//   echo 'print(1 + 1)' | node tools/micropython/run.mjs -
//
// Exit status: 0 ok, 1 uncaught exception, N for sys.exit(N), 2 usage error,
// 3 the interpreter itself failed (wasm abort, package missing).

import fs from "node:fs";
import path from "node:path";
import process from "node:process";
import { fileURLToPath, pathToFileURL } from "node:url";

const HERE = path.dirname(fileURLToPath(import.meta.url));
const PACKAGE = path.join(
  HERE,
  "node_modules",
  "@micropython",
  "micropython-webassembly-pyscript",
  "micropython.mjs",
);
const MOUNT = "/repo";
// Names never copied into the VFS: caches and tool state, not code.
const SKIP = new Set(["__pycache__", ".mypy_cache", ".pytest_cache", ".ruff_cache", "node_modules"]);

const USAGE = `usage: node run.mjs [--root DIR] [--dir REL]... [--path VFSPATH]...
                   [--heapsize BYTES] [--pystack WORDS] [--stdin-file FILE] SCRIPT|-`;

class UsageError extends Error {}

function parseArgs(argv) {
  const opts = {
    root: process.cwd(),
    dirs: [],
    paths: [],
    heapsize: 1024 * 1024,
    pystack: 8 * 1024,
    stdinFile: null,
    script: null,
  };
  const intArg = (name, value) => {
    const n = Number(value);
    if (!Number.isInteger(n) || n <= 0) {
      throw new UsageError(`${name} needs a positive integer, got ${JSON.stringify(value)}`);
    }
    return n;
  };
  for (let i = 0; i < argv.length; i++) {
    const a = argv[i];
    const next = () => {
      if (i + 1 >= argv.length) throw new UsageError(`${a} needs a value`);
      return argv[++i];
    };
    if (a === "--root") opts.root = next();
    else if (a === "--dir") opts.dirs.push(next());
    else if (a === "--path") opts.paths.push(next());
    else if (a === "--heapsize") opts.heapsize = intArg(a, next());
    else if (a === "--pystack") opts.pystack = intArg(a, next());
    else if (a === "--stdin-file") opts.stdinFile = next();
    else if (a === "-h" || a === "--help") {
      process.stdout.write(USAGE + "\n");
      process.exit(0);
    } else if (a.startsWith("--")) throw new UsageError(`unknown option ${a}`);
    else if (opts.script === null) opts.script = a;
    else throw new UsageError(`only one script allowed, got ${JSON.stringify(a)} too`);
  }
  if (opts.script === null) throw new UsageError("no script given (use - for stdin)");
  return opts;
}

// Copy a host directory tree into the Emscripten FS; returns the number of files copied.
function copyTree(FS, hostDir, vfsDir) {
  let count = 0;
  FS.mkdirTree(vfsDir);
  for (const entry of fs.readdirSync(hostDir, { withFileTypes: true })) {
    if (SKIP.has(entry.name) || entry.name.startsWith(".")) continue;
    const hostPath = path.join(hostDir, entry.name);
    const vfsPath = `${vfsDir}/${entry.name}`;
    if (entry.isDirectory()) count += copyTree(FS, hostPath, vfsPath);
    else if (entry.isFile() && !entry.name.endsWith(".pyc")) {
      FS.writeFile(vfsPath, fs.readFileSync(hostPath));
      count += 1;
    }
  }
  return count;
}

// Byte sink that forwards whole lines (or large chunks) to a Node stream.
function byteSink(stream) {
  let buf = [];
  const flush = () => {
    if (buf.length) stream.write(Uint8Array.from(buf));
    buf = [];
  };
  const push = (bytes) => {
    for (const b of bytes) {
      buf.push(b);
      if (b === 10 || buf.length >= 4096) flush();
    }
  };
  return { push, flush };
}

// Exit status for a SystemExit traceback, following CPython: int -> that code,
// no argument -> 0, anything else -> printed and 1.
function systemExitStatus(message, err) {
  const lines = message.trimEnd().split("\n");
  const last = lines[lines.length - 1];
  const arg = last.startsWith("SystemExit:") ? last.slice("SystemExit:".length).trim() : "";
  if (arg === "" || arg === "None") return 0;
  if (/^-?\d+$/.test(arg)) return Number(arg) & 0xff;
  err.push(new TextEncoder().encode(arg + "\n"));
  return 1;
}

// The outermost frame is the exec() in the boot code above, not the user's script.
function dropBootFrame(message) {
  return message.replace(/^(Traceback \(most recent call last\):\n)  File "<stdin>", line \d+, in <module>\n/, "$1");
}

async function main() {
  let opts;
  try {
    opts = parseArgs(process.argv.slice(2));
  } catch (e) {
    if (!(e instanceof UsageError)) throw e;
    process.stderr.write(`run.mjs: ${e.message}\n${USAGE}\n`);
    return 2;
  }
  if (!fs.existsSync(PACKAGE)) {
    process.stderr.write(
      `run.mjs: ${PACKAGE} is missing; install it with: npm ci --prefix ${HERE}\n`,
    );
    return 3;
  }
  let source;
  let input;
  try {
    source = fs.readFileSync(opts.script === "-" ? 0 : opts.script, "utf8");
    input = opts.stdinFile === null ? new Uint8Array(0) : fs.readFileSync(opts.stdinFile);
  } catch (e) {
    process.stderr.write(`run.mjs: cannot read ${e.path ?? "stdin"}: ${e.code ?? e.message}\n`);
    return 2;
  }
  let inputPos = 0;

  const out = byteSink(process.stdout);
  const err = byteSink(process.stderr);
  const { loadMicroPython } = await import(pathToFileURL(PACKAGE).href);
  const mp = await loadMicroPython({
    heapsize: opts.heapsize,
    pystack: opts.pystack,
    linebuffer: false,
    // The script's stdin is --stdin-file or empty: never the terminal, so a read cannot hang.
    stdin: () => (inputPos < input.length ? input[inputPos++] : null),
    stdout: (bytes) => out.push(bytes),
    stderr: (bytes) => err.push(bytes),
  });

  for (const rel of opts.dirs) {
    const hostDir = path.resolve(opts.root, rel);
    if (!fs.existsSync(hostDir) || !fs.statSync(hostDir).isDirectory()) {
      process.stderr.write(`run.mjs: --dir ${rel}: no such directory under ${opts.root}\n`);
      return 2;
    }
    const clean = path.relative(path.resolve(opts.root), hostDir).split(path.sep).join("/");
    copyTree(mp.FS, hostDir, `${MOUNT}/${clean}`);
  }
  mp.FS.mkdirTree(MOUNT);
  const scriptName = opts.script === "-" ? "<stdin>" : path.basename(opts.script);
  const scriptPath = `/tmp/${scriptName === "<stdin>" ? "__stdin__.py" : scriptName}`;
  mp.FS.writeFile(scriptPath, source);

  // Run the script from the VFS with compile() so tracebacks name its file and lines.
  const sysPath = [MOUNT, ...opts.paths];
  const boot = [
    "import sys, os",
    `for _p in reversed(${JSON.stringify(sysPath)}):`,
    "    sys.path.insert(0, _p)",
    `os.chdir(${JSON.stringify(MOUNT)})`,
    `with open(${JSON.stringify(scriptPath)}) as _f:`,
    "    _src = _f.read()",
    `_code = compile(_src, ${JSON.stringify(opts.script === "-" ? "<stdin>" : opts.script)}, "exec")`,
    "del _f, _src, _p",
    "import micropython as _mp",
    "try:",
    `    exec(_code, {"__name__": "__main__", "__file__": ${JSON.stringify(scriptPath)}})`,
    "finally:",
    // An exception escaping a heap_lock() section leaves the heap locked, and MicroPython
    // then cannot format the traceback (the interpreter hangs): unlock fully first.
    "    _mp.heap_lock()",
    "    while _mp.heap_unlock():",
    "        pass",
  ].join("\n");

  let status = 0;
  try {
    mp.runPython(boot);
  } catch (e) {
    if (e.name !== "PythonError") {
      out.flush();
      err.flush();
      process.stderr.write(`run.mjs: interpreter failure: ${e.stack || e}\n`);
      return 3;
    }
    if (e.type === "SystemExit") status = systemExitStatus(e.message, err);
    else {
      err.push(new TextEncoder().encode(dropBootFrame(e.message)));
      status = 1;
    }
  }
  out.flush();
  err.flush();
  return status;
}

main().then(
  (status) => {
    process.exitCode = status;
  },
  (e) => {
    process.stderr.write(`run.mjs: ${e.stack || e}\n`);
    process.exitCode = 3;
  },
);
