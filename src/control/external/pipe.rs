//! The child's pipes, built so that nothing the child does can block the simulation or
//! grow servoscope's memory without bound:
//!
//! - [`Outbox`]: a writer thread owns the child's stdin and holds at most one message
//!   waiting; a newer message replaces one that is still waiting (the child that stopped
//!   reading gets the latest observation once it reads again, not a backlog). Posting never
//!   blocks, so a child whose input pipe is full cannot stop a step, a timeout or Ctrl-C.
//! - [`Inbox`]: a reader thread owns the child's stdout, cuts it into lines of at most
//!   `max_line_bytes` (a longer line is read past without being kept and arrives as
//!   [`Incoming::TooLong`]) and hands them over a queue of [`INBOX_CAPACITY`] lines; lines
//!   that find the queue full are counted and dropped, so the reader keeps draining the pipe.

use crossbeam_channel::{Receiver, RecvTimeoutError, TrySendError};
use std::io::{BufRead, BufReader, Read, Write};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, PoisonError};
use std::time::{Duration, Instant};

/// Lines the reader queues before it drops the excess.
pub const INBOX_CAPACITY: usize = 64;

/// What the writer thread and the simulation share.
#[derive(Default)]
struct OutState {
    /// The message waiting to be written (at most one).
    pending: Option<Vec<u8>>,
    /// True while the writer is inside a write.
    busy: bool,
    /// No more messages: the writer finishes the pending one and closes the pipe.
    closed: bool,
    /// The write error that ended the writer (the child closed its input).
    failed: Option<String>,
}

type Shared = Arc<(Mutex<OutState>, Condvar)>;

fn lock(shared: &Shared) -> std::sync::MutexGuard<'_, OutState> {
    shared.0.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The child's input, written by a thread of its own (see the module docs).
pub struct Outbox {
    shared: Shared,
}

/// What [`Outbox::post`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Posted {
    /// The writer was idle: it writes this message now.
    Sent,
    /// The writer is still inside an earlier write (the child does not read): the message
    /// waits, replacing any earlier one that waited.
    Queued,
}

impl Outbox {
    /// Starts the writer thread on `input`.
    pub fn spawn(name: &str, input: impl Write + Send + 'static) -> std::io::Result<Self> {
        let shared: Shared = Arc::default();
        let theirs = Arc::clone(&shared);
        std::thread::Builder::new()
            .name(format!("external-{name}-in"))
            .spawn(move || write_loop(&theirs, input))?;
        Ok(Self { shared })
    }

    /// Hands `line` (a whole line, newline included) to the writer without waiting. An error
    /// says why the writer stopped (the child closed its input).
    pub fn post(&self, line: Vec<u8>) -> Result<Posted, String> {
        let mut s = lock(&self.shared);
        if let Some(e) = &s.failed {
            return Err(e.clone());
        }
        if s.closed {
            return Err("input closed".into());
        }
        let posted = if s.busy || s.pending.is_some() {
            Posted::Queued
        } else {
            Posted::Sent
        };
        s.pending = Some(line);
        self.shared.1.notify_all();
        Ok(posted)
    }

    /// True when every message posted so far has been written into the pipe.
    pub fn delivered(&self) -> bool {
        let s = lock(&self.shared);
        !s.busy && s.pending.is_none()
    }

    /// Waits up to `timeout` for every posted message to be written; true if they were.
    pub fn wait_delivered(&self, timeout: Duration) -> bool {
        let until = Instant::now() + timeout;
        let mut s = lock(&self.shared);
        while (s.busy || s.pending.is_some()) && s.failed.is_none() {
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return false;
            }
            s = self
                .shared
                .1
                .wait_timeout(s, left)
                .unwrap_or_else(PoisonError::into_inner)
                .0;
        }
        s.failed.is_none()
    }

    /// No more messages: the writer writes what waits and closes the pipe (the child reads
    /// end of file). Never waits.
    pub fn close(&self) {
        lock(&self.shared).closed = true;
        self.shared.1.notify_all();
    }
}

fn write_loop(shared: &Shared, mut input: impl Write) {
    loop {
        let message = {
            let mut s = lock(shared);
            while s.pending.is_none() && !s.closed {
                s = shared.1.wait(s).unwrap_or_else(PoisonError::into_inner);
            }
            match s.pending.take() {
                Some(m) => {
                    s.busy = true;
                    m
                }
                None => return, // closed: dropping `input` closes the pipe
            }
        };
        let written = input.write_all(&message).and_then(|()| input.flush());
        let mut s = lock(shared);
        s.busy = false;
        if let Err(e) = written {
            s.failed = Some(e.to_string());
            shared.1.notify_all();
            return;
        }
        shared.1.notify_all();
    }
}

/// One item from the child's output.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Incoming {
    /// A line, without its `\n` (or `\r\n`); invalid UTF-8 replaced by U+FFFD.
    Line(String),
    /// A line longer than `max_line_bytes`: read past, not kept.
    TooLong {
        /// Its length, bytes (without the newline).
        bytes: u64,
    },
}

/// The child's output, read by a thread of its own (see the module docs).
pub struct Inbox {
    rx: Receiver<Incoming>,
    dropped: Arc<AtomicU64>,
    /// When the reader started.
    origin: Instant,
    /// Nanoseconds after `origin` of the last read that got bytes (a child writing a long
    /// line is alive before the line ends).
    last_read_ns: Arc<AtomicU64>,
}

/// A reader that notes the time of every read that gets bytes.
struct Stamped<R> {
    inner: R,
    origin: Instant,
    last_read_ns: Arc<AtomicU64>,
}

impl<R: Read> Read for Stamped<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        if n > 0 {
            let ns = u64::try_from(self.origin.elapsed().as_nanos()).unwrap_or(u64::MAX);
            self.last_read_ns.store(ns, Ordering::Relaxed);
        }
        Ok(n)
    }
}

/// Why [`Inbox::recv_timeout`] returned without a line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NoLine {
    /// Nothing within the time.
    Timeout,
    /// The child closed its output (or exited).
    Closed,
}

impl Inbox {
    /// Starts the reader thread on `output`.
    pub fn spawn(
        name: &str,
        output: impl Read + Send + 'static,
        max_line_bytes: usize,
    ) -> std::io::Result<Self> {
        let (tx, rx) = crossbeam_channel::bounded(INBOX_CAPACITY);
        let dropped = Arc::new(AtomicU64::new(0));
        let counter = Arc::clone(&dropped);
        let origin = Instant::now();
        let last_read_ns = Arc::new(AtomicU64::new(0));
        let stamped = Stamped {
            inner: output,
            origin,
            last_read_ns: Arc::clone(&last_read_ns),
        };
        std::thread::Builder::new()
            .name(format!("external-{name}-out"))
            .spawn(move || {
                let mut reader = BufReader::with_capacity(64 << 10, stamped);
                let mut buf = Vec::new();
                while let Ok(Some(item)) = read_line_bounded(&mut reader, max_line_bytes, &mut buf)
                {
                    match tx.try_send(item) {
                        Ok(()) => {}
                        Err(TrySendError::Full(_)) => {
                            counter.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(TrySendError::Disconnected(_)) => return,
                    }
                }
            })?;
        Ok(Self {
            rx,
            dropped,
            origin,
            last_read_ns,
        })
    }

    /// When the child last wrote anything (part of a line counts).
    pub fn last_activity(&self) -> Instant {
        self.origin + Duration::from_nanos(self.last_read_ns.load(Ordering::Relaxed))
    }

    /// The next item, waiting up to `timeout`.
    pub fn recv_timeout(&self, timeout: Duration) -> Result<Incoming, NoLine> {
        self.rx.recv_timeout(timeout).map_err(|e| match e {
            RecvTimeoutError::Timeout => NoLine::Timeout,
            RecvTimeoutError::Disconnected => NoLine::Closed,
        })
    }

    /// Lines dropped because the queue was full since the last call.
    pub fn take_dropped(&self) -> u64 {
        self.dropped.swap(0, Ordering::Relaxed)
    }
}

/// Reads one line of at most `max_bytes` bytes (newline excluded) into `buf`; a longer line
/// is consumed up to its newline without being kept. `Ok(None)` at end of file (a last line
/// without a newline is still returned).
pub fn read_line_bounded(
    reader: &mut impl BufRead,
    max_bytes: usize,
    buf: &mut Vec<u8>,
) -> std::io::Result<Option<Incoming>> {
    buf.clear();
    let mut total: u64 = 0;
    let mut saw_any = false;
    loop {
        let available = match reader.fill_buf() {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        };
        if available.is_empty() {
            if !saw_any {
                return Ok(None);
            }
            break;
        }
        saw_any = true;
        let newline = available.iter().position(|&b| b == b'\n');
        let chunk = &available[..newline.unwrap_or(available.len())];
        total += chunk.len() as u64;
        if total <= max_bytes as u64 {
            buf.extend_from_slice(chunk);
        } else if !buf.is_empty() {
            // Over the limit: nothing of this line is kept.
            *buf = Vec::new();
        }
        let used = newline.map_or(available.len(), |i| i + 1);
        reader.consume(used);
        if newline.is_some() {
            break;
        }
    }
    if total > max_bytes as u64 {
        return Ok(Some(Incoming::TooLong { bytes: total }));
    }
    if buf.last() == Some(&b'\r') {
        buf.pop();
    }
    Ok(Some(Incoming::Line(
        String::from_utf8_lossy(buf).into_owned(),
    )))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    fn lines(input: &[u8], max: usize) -> Vec<Incoming> {
        let mut r = BufReader::with_capacity(7, Cursor::new(input.to_vec()));
        let mut buf = Vec::new();
        let mut out = Vec::new();
        while let Some(item) = read_line_bounded(&mut r, max, &mut buf).unwrap() {
            out.push(item);
        }
        out
    }

    #[test]
    fn lines_are_cut_at_the_limit_and_long_ones_dropped() {
        let line = |s: &str| Incoming::Line(s.into());
        assert_eq!(
            lines(b"a\r\nbb\n\nccc", 10),
            [line("a"), line("bb"), line(""), line("ccc")]
        );
        assert_eq!(
            lines(b"0123456789\n0123456789A\nok\n", 10),
            [
                line("0123456789"),
                Incoming::TooLong { bytes: 11 },
                line("ok")
            ]
        );
        assert_eq!(lines(b"\xff\x00x\n", 10), [line("\u{fffd}\u{0}x")]);
        assert_eq!(lines(b"", 10), []);
    }

    #[test]
    fn an_endless_line_is_read_past_in_bounded_memory() {
        // 256 MiB without a newline, then a good line: nothing of the long line is kept.
        let long = std::io::repeat(b'x').take(256 << 20);
        let mut r = BufReader::new(long.chain(Cursor::new(b"\nok\n".to_vec())));
        let mut buf = Vec::new();
        let first = read_line_bounded(&mut r, 1 << 20, &mut buf).unwrap();
        assert_eq!(first, Some(Incoming::TooLong { bytes: 256 << 20 }));
        assert!(buf.capacity() <= 2 << 20, "kept {} bytes", buf.capacity());
        let second = read_line_bounded(&mut r, 1 << 20, &mut buf).unwrap();
        assert_eq!(second, Some(Incoming::Line("ok".into())));
    }

    /// A writer that blocks until released, like a pipe whose reader stopped reading.
    struct Stuck(Arc<(Mutex<bool>, Condvar)>);

    impl Write for Stuck {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            let mut open = self.0 .0.lock().unwrap();
            while !*open {
                open = self.0 .1.wait(open).unwrap();
            }
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn posting_never_blocks_on_a_stuck_pipe_and_keeps_only_the_latest() {
        let gate = Arc::new((Mutex::new(false), Condvar::new()));
        let out = Outbox::spawn("test", Stuck(Arc::clone(&gate))).unwrap();
        assert_eq!(out.post(b"1\n".to_vec()), Ok(Posted::Sent));
        assert!(!out.wait_delivered(Duration::from_millis(50)));
        for i in 2..1000 {
            assert_eq!(out.post(format!("{i}\n").into_bytes()), Ok(Posted::Queued));
        }
        assert!(!out.delivered());
        *gate.0.lock().unwrap() = true;
        gate.1.notify_all();
        assert!(out.wait_delivered(Duration::from_secs(5)));
        out.close();
    }
}
