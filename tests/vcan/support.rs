//! Shared helpers: the interface pool, per-test work folders, child processes with
//! deadlines, candump log parsing.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Condvar, Mutex, OnceLock};
use std::thread::sleep;
use std::time::{Duration, Instant};

/// Environment variable with the comma-separated vcan interfaces tests may use.
pub const IFACES_VAR: &str = "DSLV_VCAN";
/// Environment variable with a writable folder where tests keep their files (optional).
pub const WORKDIR_VAR: &str = "DSLV_VCAN_WORKDIR";

/// Generous deadline for anything that should happen "at once", scaled for QEMU's
/// software emulation (TCG), where everything runs several times slower than natively.
pub const PROMPT: Duration = Duration::from_secs(10);

/// The emulated plant's simulator step for `dslv emulate --dt-ms` [ms]: under QEMU's
/// software emulation the default 5 ms step costs most of a vCPU (about 7 % of a core
/// natively for gateway and emulator together, and float-heavy code runs tens of times
/// slower under TCG), and a plant that falls behind delays the drives' TPDOs until the
/// gateway's feedback watchdog stops the run (seen in CI). 20 ms is a quarter of the
/// cost; a 30 s `variable` run ends within 4 mm of the 5 ms one.
pub const EMULATOR_DT_MS: &str = "20";

struct Pool {
    free: Mutex<Vec<String>>,
    returned: Condvar,
}

fn pool() -> &'static Pool {
    static POOL: OnceLock<Pool> = OnceLock::new();
    POOL.get_or_init(|| {
        let list = std::env::var(IFACES_VAR).unwrap_or_default();
        let free: Vec<String> = list
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(String::from)
            .collect();
        Pool {
            free: Mutex::new(free),
            returned: Condvar::new(),
        }
    })
}

/// One vcan interface owned by one test until dropped.
pub struct Vcan {
    name: String,
}

impl Vcan {
    /// Takes a free interface from `DSLV_VCAN`, waiting while all are in use.
    ///
    /// Panics (fails the test) when `DSLV_VCAN` names none: a vcan test must never pass
    /// without having touched a CAN interface.
    pub fn take() -> Vcan {
        let p = pool();
        let mut free = p.free.lock().expect("pool lock");
        if free.is_empty()
            && std::env::var(IFACES_VAR)
                .unwrap_or_default()
                .trim()
                .is_empty()
        {
            panic!(
                "{IFACES_VAR} is not set: this test needs a vcan interface. \
                 Run scripts/vcan-tests, or set {IFACES_VAR}=vcan0 on a host with CAN."
            );
        }
        loop {
            if let Some(name) = free.pop() {
                let path = format!("/sys/class/net/{name}");
                assert!(
                    Path::new(&path).exists(),
                    "{IFACES_VAR} names {name}, but there is no such interface"
                );
                return Vcan { name };
            }
            free = p.returned.wait(free).expect("pool lock");
        }
    }

    /// The interface name, e.g. `vcan0`.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The `--bus` argument of the dslv commands for this interface.
    #[allow(dead_code)]
    pub fn bus_arg(&self) -> String {
        format!("socketcan:{}", self.name)
    }
}

impl Drop for Vcan {
    fn drop(&mut self) {
        let p = pool();
        if let Ok(mut free) = p.free.lock() {
            free.push(std::mem::take(&mut self.name));
            p.returned.notify_one();
        }
    }
}

/// A fresh folder for one test's files, in `TMPDIR` (a tmpfs in the VM: fast, so candump
/// and the recorders never wait on 9p). When `DSLV_VCAN_WORKDIR` is set, the files are
/// copied to `DSLV_VCAN_WORKDIR/<test>/` when the test ends, passed or failed, so they
/// outlive the VM and can be inspected on the host.
pub struct WorkDir {
    temp: tempfile::TempDir,
    keep: Option<PathBuf>,
}

impl WorkDir {
    /// Creates the folder for the test called `test`.
    pub fn new(test: &str) -> WorkDir {
        let temp = tempfile::Builder::new()
            .prefix(&format!("vcan-{test}-"))
            .tempdir()
            .expect("temporary folder");
        let keep = match std::env::var_os(WORKDIR_VAR) {
            Some(base) if !base.is_empty() => {
                let path = PathBuf::from(base).join(test);
                let _ = std::fs::remove_dir_all(&path);
                Some(path)
            }
            _ => None,
        };
        WorkDir { temp, keep }
    }

    /// `folder/name`.
    pub fn file(&self, name: &str) -> PathBuf {
        self.temp.path().join(name)
    }
}

impl Drop for WorkDir {
    fn drop(&mut self) {
        let Some(keep) = &self.keep else { return };
        if std::fs::create_dir_all(keep).is_err() {
            return;
        }
        if let Ok(entries) = std::fs::read_dir(self.temp.path()) {
            for e in entries.flatten() {
                let _ = std::fs::copy(e.path(), keep.join(e.file_name()));
            }
        }
    }
}

/// A child process killed when dropped, with stdout and stderr captured to files.
pub struct Proc {
    child: Option<Child>,
    label: String,
    stdout: PathBuf,
    stderr: PathBuf,
}

impl Proc {
    /// Starts `cmd` with its output going to `<dir>/<label>.out` and `.err`.
    pub fn spawn(mut cmd: Command, dir: &WorkDir, label: &str) -> Proc {
        let stdout = dir.file(&format!("{label}.out"));
        let stderr = dir.file(&format!("{label}.err"));
        cmd.stdin(Stdio::null())
            .stdout(File::create(&stdout).expect("stdout file"))
            .stderr(File::create(&stderr).expect("stderr file"));
        let child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {label} ({cmd:?}): {e}"));
        Proc {
            child: Some(child),
            label: label.to_string(),
            stdout,
            stderr,
        }
    }

    /// Process id.
    #[allow(dead_code)]
    pub fn id(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    /// What the process wrote to stdout so far.
    pub fn stdout(&self) -> String {
        read_lossy(&self.stdout)
    }

    /// What the process wrote to stdout from byte `offset` on.
    pub fn stdout_from(&self, offset: usize) -> String {
        let mut bytes = Vec::new();
        if let Ok(mut f) = File::open(&self.stdout)
            && f.seek(SeekFrom::Start(offset as u64)).is_ok()
        {
            let _ = f.read_to_end(&mut bytes);
        }
        String::from_utf8_lossy(&bytes).into_owned()
    }

    /// What the process wrote to stderr so far.
    pub fn stderr(&self) -> String {
        read_lossy(&self.stderr)
    }

    /// Sends a signal by name (`INT`, `TERM`, `STOP`, `CONT`, ...) with `kill(1)`.
    #[allow(dead_code)]
    pub fn signal(&self, sig: &str) {
        let status = Command::new("kill")
            .arg(format!("-{sig}"))
            .arg(self.id().to_string())
            .status()
            .expect("run kill");
        assert!(status.success(), "kill -{sig} {} failed", self.label);
    }

    /// Waits up to `limit` for the process to exit; `None` if it is still running.
    pub fn wait_timeout(&mut self, limit: Duration) -> Option<std::process::ExitStatus> {
        let start = Instant::now();
        let child = self.child.as_mut()?;
        loop {
            match child.try_wait() {
                Ok(Some(status)) => return Some(status),
                Ok(None) if start.elapsed() < limit => sleep(Duration::from_millis(20)),
                _ => return None,
            }
        }
    }

    /// Waits for exit; fails the test with the captured output if it takes over `limit`.
    #[allow(dead_code)]
    pub fn wait_exit(&mut self, limit: Duration) -> std::process::ExitStatus {
        match self.wait_timeout(limit) {
            Some(s) => s,
            None => panic!(
                "{} still running after {limit:?}\n--- stdout\n{}\n--- stderr\n{}",
                self.label,
                self.stdout(),
                self.stderr()
            ),
        }
    }

    /// Polls `cond(stdout)` until it holds or `limit` passes; returns whether it held.
    pub fn wait_stdout(&self, limit: Duration, cond: impl Fn(&str) -> bool) -> bool {
        let start = Instant::now();
        loop {
            if cond(&self.stdout()) {
                return true;
            }
            if start.elapsed() > limit {
                return false;
            }
            sleep(Duration::from_millis(20));
        }
    }

    /// Kills the process (if running) and reaps it.
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

fn read_lossy(path: &Path) -> String {
    let mut bytes = Vec::new();
    if let Ok(mut f) = File::open(path) {
        let _ = f.read_to_end(&mut bytes);
    }
    String::from_utf8_lossy(&bytes).into_owned()
}

/// One frame as `candump -L` logs it: `(1700000000.123456) vcan0 123#DEADBEEF`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LoggedFrame {
    /// Time stamp in microseconds.
    pub t_us: u64,
    /// Interface name.
    pub iface: String,
    /// Identifier, including the error flag (0x2000_0000) for error frames.
    pub id: u32,
    /// Whether the identifier was written as an extended (8-digit) one.
    pub extended: bool,
    /// Data bytes.
    pub data: Vec<u8>,
}

/// Bit 29 of a SocketCAN identifier: an error frame.
pub const CAN_ERR_FLAG: u32 = 0x2000_0000;

/// Parses one `candump -L` line (classic CAN frames; remote frames as `R` with no data).
pub fn parse_candump_line(line: &str) -> Result<LoggedFrame, String> {
    let mut fields = line.split_whitespace();
    let ts = fields.next().ok_or("empty line")?;
    let iface = fields.next().ok_or("no interface")?.to_string();
    let frame = fields.next().ok_or("no frame")?;
    let ts = ts
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(|| format!("bad time stamp {ts}"))?;
    let (sec, usec) = ts.split_once('.').ok_or("time stamp without fraction")?;
    if usec.len() != 6 {
        return Err(format!("time stamp {ts} must have 6 fractional digits"));
    }
    let t_us = sec.parse::<u64>().map_err(|e| e.to_string())? * 1_000_000
        + usec.parse::<u64>().map_err(|e| e.to_string())?;
    let (id, data) = frame
        .split_once('#')
        .ok_or_else(|| format!("no # in {frame}"))?;
    let extended = match id.len() {
        3 => false,
        8 => true,
        _ => return Err(format!("identifier {id} is neither 3 nor 8 hex digits")),
    };
    let id = u32::from_str_radix(id, 16).map_err(|e| format!("identifier {id}: {e}"))?;
    let data = if data.starts_with('R') {
        Vec::new()
    } else {
        if data.len() % 2 != 0 || data.len() > 16 {
            return Err(format!("bad data field {data}"));
        }
        (0..data.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&data[i..i + 2], 16).map_err(|e| e.to_string()))
            .collect::<Result<_, _>>()?
    };
    Ok(LoggedFrame {
        t_us,
        iface,
        id,
        extended,
        data,
    })
}

/// Parses a whole log; fails on the first malformed line.
pub fn parse_candump(text: &str) -> Vec<LoggedFrame> {
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| parse_candump_line(l).unwrap_or_else(|e| panic!("bad log line {l:?}: {e}")))
        .collect()
}

/// Formats a frame for `cansend` (`123#0102`).
pub fn cansend_arg(id: u32, data: &[u8]) -> String {
    let hex: String = data.iter().map(|b| format!("{b:02X}")).collect();
    if id > 0x7FF {
        format!("{id:08X}#{hex}")
    } else {
        format!("{id:03X}#{hex}")
    }
}

/// Runs `cansend IFACE FRAME` and asserts it succeeded.
pub fn cansend(iface: &str, id: u32, data: &[u8]) {
    let frame = cansend_arg(id, data);
    let out = Command::new("cansend")
        .arg(iface)
        .arg(&frame)
        .output()
        .expect("run cansend (Debian package can-utils)");
    assert!(
        out.status.success(),
        "cansend {iface} {frame} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Starts `candump -L IFACE` and waits until it demonstrably captures: it sends probe
/// frames with id `probe_id` until one shows up in the log.
pub fn start_candump(vcan: &Vcan, dir: &WorkDir, label: &str, probe_id: u32) -> Proc {
    let mut cmd = Command::new("candump");
    // A 4 MiB receive buffer: under emulation candump is descheduled for long stretches,
    // and the default (~200 KiB) overflows and drops frames.
    cmd.arg("-L").arg("-r").arg("4194304").arg(vcan.name());
    let dump = Proc::spawn(cmd, dir, label);
    let probe = cansend_arg(probe_id, &[]);
    let start = Instant::now();
    while start.elapsed() < PROMPT {
        cansend(vcan.name(), probe_id, &[]);
        if dump.wait_stdout(Duration::from_millis(200), |s| s.contains(&probe)) {
            return dump;
        }
    }
    panic!(
        "candump on {} captured nothing in {PROMPT:?}: {}",
        vcan.name(),
        dump.stderr()
    );
}

/// configs/can/vehicle.toml with `[timing]` relaxed for emulation, written to
/// `gateway.toml` in `dir`: the cycle at `cycle_us`, timeouts 10-40x the vehicle's (under
/// TCG the emulated drives answer SDOs 0.1-1 s late when the host is busy; still far
/// shorter than the runs, so every safety path is exercised the same way), then `extra`
/// (later keys win). Keys `navigation_*` are optional in vehicle.toml (default 0); every
/// other key must already be there, so a renamed field fails the test.
pub fn relaxed_gateway_config(dir: &WorkDir, cycle_us: i64, extra: &[(&str, i64)]) -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/can/vehicle.toml");
    let text = std::fs::read_to_string(&src).expect("configs/can/vehicle.toml");
    let mut cfg: toml::Table = toml::from_str(&text).expect("vehicle.toml parses");
    let timing = cfg
        .get_mut("timing")
        .and_then(toml::Value::as_table_mut)
        .expect("[timing] section");
    for (key, value) in [
        ("cycle_period_us", cycle_us),
        ("sdo_timeout_ms", 3_000),
        ("boot_timeout_ms", 10_000),
        ("enable_step_timeout_ms", 5_000),
        ("stop_step_timeout_ms", 1_500),
        ("gateway_heartbeat_ms", 200),
        ("drive_heartbeat_ms", 200),
        ("drive_heartbeat_timeout_ms", 3_000),
        ("gateway_heartbeat_timeout_ms", 3_000),
        ("feedback_timeout_ms", 2_000),
        ("rpdo_timeout_ms", 2_000),
    ]
    .into_iter()
    .chain(extra.iter().copied())
    {
        assert!(
            timing.contains_key(key) || key.starts_with("navigation_"),
            "vehicle.toml has no timing.{key}"
        );
        timing.insert(key.to_string(), toml::Value::Integer(value));
    }
    let path = dir.file("gateway.toml");
    std::fs::write(&path, toml::to_string(&cfg).expect("serialise")).expect("write config");
    path
}

/// Rewrites the gateway config at `path` (as written by [`relaxed_gateway_config`]) after
/// `edit` changed its table, for values outside `[timing]`.
pub fn edit_config(path: &Path, edit: impl FnOnce(&mut toml::Table)) {
    let text = std::fs::read_to_string(path).expect("read the test config");
    let mut cfg: toml::Table = toml::from_str(&text).expect("the test config parses");
    edit(&mut cfg);
    std::fs::write(path, toml::to_string(&cfg).expect("serialise")).expect("write config");
}

/// The `[section]` table of a gateway config, which must exist.
pub fn section<'a>(cfg: &'a mut toml::Table, name: &str) -> &'a mut toml::Table {
    cfg.get_mut(name)
        .and_then(toml::Value::as_table_mut)
        .unwrap_or_else(|| panic!("[{name}] section"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candump_lines_parse_standard_extended_and_error_frames() {
        let f = parse_candump_line("(1700000000.000123) vcan0 605#4041600000000000").unwrap();
        assert_eq!(f.t_us, 1_700_000_000_000_123);
        assert_eq!(f.iface, "vcan0");
        assert_eq!(f.id, 0x605);
        assert!(!f.extended);
        assert_eq!(f.data, vec![0x40, 0x41, 0x60, 0, 0, 0, 0, 0]);
        let e = parse_candump_line("(1.000000) vcan1 20000040#0000000000000000").unwrap();
        assert_eq!(e.id, CAN_ERR_FLAG | 0x40);
        assert!(e.extended);
        let empty = parse_candump_line("(1.000000) vcan1 080#").unwrap();
        assert!(empty.data.is_empty());
    }

    #[test]
    fn malformed_candump_lines_are_errors() {
        for bad in [
            "",
            "(1.0) vcan0 123#00",
            "(1.000000) vcan0 1234#00",
            "(1.000000) vcan0 123#0",
            "(1.000000) vcan0 123-00",
            "1.000000 vcan0 123#00",
            "(1.000000) vcan0 123#000000000000000000",
        ] {
            assert!(parse_candump_line(bad).is_err(), "{bad:?} parsed");
        }
    }

    #[test]
    fn cansend_args_use_candump_spelling() {
        assert_eq!(cansend_arg(0x80, &[]), "080#");
        assert_eq!(cansend_arg(0x605, &[0x40, 0x41]), "605#4041");
        assert_eq!(
            cansend_arg(0x2000_0040, &[0; 8]),
            "20000040#0000000000000000"
        );
    }
}
