//! The docs cannot drift: every block of servoscope output that README.md, docs/*.md or
//! deploy/README.md quotes is tied to the command that prints it, and is compared with what
//! the binary prints now.
//!
//! A quoted block is an HTML comment naming the command, then a fenced block holding what
//! it prints on stdout:
//!
//! ````text
//! <!-- check: servoscope experiment table3 --runs 4 --nlift 66 -->
//! ```text
//! (the output)
//! ```
//! ````
//!
//! Options follow the command after ` | `: `tables` quotes only the output's tables, `keep
//! A; B` only the lines holding one of the substrings (with the header of their table; with
//! `tables` too, only table rows), `mask C; D` hides more columns than the timing columns,
//! which are always hidden (their header names a time unit, `wall` or `speed`, `p99` or
//! `fit s`; in prose, a number before `ms`, `µs`, ` s wall` or `× real time`). Tables are
//! compared cell by cell, so the alignment, which follows the widest cell, does not matter.
//!
//! After a change that is *meant* to change results, rewrite the quoted blocks from the
//! binary (only the blocks that differ beyond their timings) and say why in the commit:
//! `SERVOSCOPE_BLESS=1 cargo test --release --locked docs`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The pages that quote servoscope's output.
fn pages() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut pages = vec![root.join("README.md"), root.join("deploy/README.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root.join("docs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "md"))
        .collect();
    docs.sort();
    pages.extend(docs);
    pages
}

/// One quoted block: the command, its options, and where the block's lines are.
#[derive(Debug, Clone)]
struct Quote {
    /// The arguments after `servoscope`.
    args: Vec<String>,
    /// `keep`: only the lines holding one of these (and their table's header).
    keep: Vec<String>,
    /// `mask`: more column headers to hide.
    mask: Vec<String>,
    /// `tables`: only the tables of the output.
    tables: bool,
    /// 1-based line of the marker.
    line: usize,
    /// The block's lines: `lines[first..end]` of the page.
    first: usize,
    end: usize,
}

impl Quote {
    fn command(&self) -> String {
        format!("servoscope {}", self.args.join(" "))
    }
}

/// Splits a command line on whitespace; double quotes group words.
fn split_args(s: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut quoted = false;
    let mut any = false;
    for c in s.chars() {
        match c {
            '"' => {
                quoted = !quoted;
                any = true;
            }
            c if c.is_whitespace() && !quoted => {
                if any {
                    out.push(std::mem::take(&mut cur));
                    any = false;
                }
            }
            c => {
                cur.push(c);
                any = true;
            }
        }
    }
    if any {
        out.push(cur);
    }
    out
}

/// Every quoted block of a page, or what is wrong with a marker.
fn quotes(page: &str) -> Result<Vec<Quote>, String> {
    let lines: Vec<&str> = page.lines().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        let t = lines[i].trim();
        let Some(rest) = t.strip_prefix("<!-- check:") else {
            i += 1;
            continue;
        };
        let line = i + 1;
        let body = rest
            .strip_suffix("-->")
            .ok_or_else(|| format!("line {line}: a check marker ends on its own line with -->"))?;
        let mut parts = body.split(" | ");
        let cmd = split_args(parts.next().unwrap_or(""));
        if cmd.first().map(String::as_str) != Some("servoscope") || cmd.len() < 2 {
            return Err(format!("line {line}: the marker names `servoscope ARGS`"));
        }
        let (mut keep, mut mask, mut tables) = (Vec::new(), Vec::new(), false);
        for opt in parts {
            let opt = opt.trim();
            let list = |s: &str| -> Vec<String> {
                s.split(';')
                    .map(|x| x.trim().to_string())
                    .filter(|x| !x.is_empty())
                    .collect()
            };
            if opt == "tables" {
                tables = true;
            } else if let Some(s) = opt.strip_prefix("keep ") {
                keep.extend(list(s));
            } else if let Some(s) = opt.strip_prefix("mask ") {
                mask.extend(list(s));
            } else {
                return Err(format!(
                    "line {line}: unknown option `{opt}` (keep, mask, tables)"
                ));
            }
        }
        let fence = i + 1;
        if lines.get(fence).map(|l| l.trim()) != Some("```text") {
            return Err(format!(
                "line {line}: the marker is followed by a ```text block on the next line"
            ));
        }
        let first = fence + 1;
        let end = (first..lines.len())
            .find(|&k| lines[k].trim() == "```")
            .ok_or_else(|| format!("line {line}: the quoted block is not closed"))?;
        out.push(Quote {
            args: cmd[1..].to_vec(),
            keep,
            mask,
            tables,
            line,
            first,
            end,
        });
        i = end + 1;
    }
    Ok(out)
}

/// A table's separator line: runs of dashes between spaces.
fn is_rule(line: &str) -> bool {
    let t = line.trim();
    !t.is_empty() && t.chars().all(|c| c == '-' || c == ' ') && t.contains("--")
}

/// Column spans (char offsets) of a separator line.
fn spans(rule: &str) -> Vec<(usize, usize)> {
    let chars: Vec<char> = rule.chars().collect();
    let mut out = Vec::new();
    let mut k = 0;
    while k < chars.len() {
        if chars[k] == '-' {
            let start = k;
            while k < chars.len() && chars[k] == '-' {
                k += 1;
            }
            out.push((start, k));
        } else {
            k += 1;
        }
    }
    out
}

/// The cells of `line` under the columns `spans`: each column reaches to the next one.
fn cells(line: &str, spans: &[(usize, usize)]) -> Vec<String> {
    let chars: Vec<char> = line.chars().collect();
    (0..spans.len())
        .map(|c| {
            let from = spans[c].0.min(chars.len());
            let to = spans
                .get(c + 1)
                .map_or(chars.len(), |s| s.0)
                .min(chars.len());
            chars[from..to]
                .iter()
                .collect::<String>()
                .trim()
                .to_string()
        })
        .collect()
}

/// Whether `line` is a row of the table whose columns are `spans`: nothing in the gaps
/// between the columns, nothing past the last.
fn fits(line: &str, spans: &[(usize, usize)]) -> bool {
    let chars: Vec<char> = line.trim_end().chars().collect();
    let last = spans.last().map_or(0, |s| s.1);
    chars.len() <= last
        && spans
            .windows(2)
            .all(|w| (w[0].1..w[1].0).all(|k| chars.get(k).is_none_or(|c| *c == ' ')))
}

/// Whether a column holds a timing (never compared).
fn timing_header(h: &str, extra: &[String]) -> bool {
    let h = h.trim();
    ["µs", "ms", "wall", "speed", "p99", "secs", "fit s"]
        .iter()
        .any(|u| h.contains(u))
        || extra.iter().any(|m| m == h)
}

/// A prose line with its timings hidden: a number directly before `ms`, `µs`, `us`,
/// ` s wall`, `s wall`, or after `in ` and before ` s`.
fn mask_prose(line: &str) -> String {
    let chars: Vec<char> = line.chars().collect();
    let mut out = String::new();
    let mut k = 0;
    while k < chars.len() {
        let c = chars[k];
        let starts_number = c.is_ascii_digit()
            && (k == 0 || !(chars[k - 1].is_alphanumeric() || chars[k - 1] == '_'));
        if starts_number {
            let mut e = k;
            while e < chars.len() && (chars[e].is_ascii_digit() || chars[e] == '.') {
                e += 1;
            }
            let after: String = chars[e..].iter().take(8).collect();
            let before: String = chars[..k].iter().rev().take(3).collect::<String>();
            let timing = [
                "ms", " ms", "µs", " µs", "us", " us", " s wall", "s wall", "× real", "x real",
            ]
            .iter()
            .any(|u| after.starts_with(u))
                || (before == " ni" && after.starts_with(" s"));
            if timing {
                out.push('~');
            } else {
                out.extend(&chars[k..e]);
            }
            k = e;
        } else {
            out.push(c);
            k += 1;
        }
    }
    out
}

/// The table being read: each column's byte span, and whether it is hidden.
type TableColumns = (Vec<(usize, usize)>, Vec<bool>);

/// The lines of a quoted block as they are compared: table rows as their cells (timing
/// columns hidden), prose with its timings hidden, blank lines dropped.
fn normalise(text: &str, mask: &[String]) -> Vec<String> {
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    let mut table: Option<TableColumns> = None;
    for (k, line) in lines.iter().enumerate() {
        if line.trim().is_empty() {
            table = None;
            continue;
        }
        if lines.get(k + 1).is_some_and(|l| is_rule(l)) {
            let sp = spans(lines[k + 1]);
            let header = cells(line, &sp);
            let hidden = header.iter().map(|h| timing_header(h, mask)).collect();
            out.push(format!("header: {}", header.join(" | ")));
            table = Some((sp, hidden));
            continue;
        }
        if is_rule(line) {
            continue;
        }
        if table.as_ref().is_some_and(|(sp, _)| !fits(line, sp)) {
            table = None;
        }
        match &table {
            Some((sp, hidden)) => {
                let row: Vec<String> = cells(line, sp)
                    .into_iter()
                    .zip(hidden)
                    .map(|(c, &h)| if h { "~".to_string() } else { c })
                    .collect();
                out.push(format!("row: {}", row.join(" | ")));
            }
            None => out.push(mask_prose(line.trim_end())),
        }
    }
    out
}

/// The output lines a quote keeps: all of them; with `tables`, only its tables; with
/// `keep`, the lines holding one of `keep` and the header and separator of their table.
fn filter(output: &str, keep: &[String], tables: bool) -> String {
    if keep.is_empty() && !tables {
        return output.to_string();
    }
    let lines: Vec<&str> = output.lines().collect();
    let mut out = String::new();
    let mut header: Option<(usize, bool)> = None;
    for (k, line) in lines.iter().enumerate() {
        if line.trim().is_empty() {
            header = None;
            continue;
        }
        if lines.get(k + 1).is_some_and(|l| is_rule(l)) {
            header = Some((k, false));
            continue;
        }
        if is_rule(line) {
            continue;
        }
        if header.is_some_and(|(h, _)| !fits(line, &spans(lines[h + 1]))) {
            header = None;
        }
        let wanted = if keep.is_empty() {
            header.is_some()
        } else {
            (header.is_some() || !tables) && keep.iter().any(|s| line.contains(s.as_str()))
        };
        if wanted {
            if let Some((h, false)) = header {
                out.push_str(lines[h]);
                out.push('\n');
                out.push_str(lines[h + 1]);
                out.push('\n');
                header = Some((h, true));
            }
            out.push_str(line);
            out.push('\n');
        }
    }
    out
}

/// What differs between a quoted block and the binary's output, as readable lines.
fn differences(quoted: &str, printed: &str, mask: &[String]) -> Option<String> {
    let a = normalise(quoted, mask);
    let b = normalise(printed, mask);
    if a == b {
        return None;
    }
    let mut msg = String::new();
    for k in 0..a.len().max(b.len()) {
        let (x, y) = (a.get(k), b.get(k));
        if x != y {
            msg.push_str(&format!(
                "    page:   {}\n    binary: {}\n",
                x.map_or("(nothing)", String::as_str),
                y.map_or("(nothing)", String::as_str)
            ));
        }
    }
    Some(msg)
}

/// Checks one page against `run` (the binary's stdout for a quote's arguments); returns
/// the page rewritten from the binary (the blocks that differ) and the mismatches.
fn check_page(
    name: &str,
    page: &str,
    run: &mut dyn FnMut(&Quote) -> String,
) -> (String, Vec<String>) {
    let quotes = match quotes(page) {
        Ok(q) => q,
        Err(e) => return (page.to_string(), vec![format!("{name}: {e}")]),
    };
    let lines: Vec<&str> = page.lines().collect();
    let mut rewritten: Vec<String> = Vec::new();
    let mut mismatches = Vec::new();
    let mut next = 0;
    for q in &quotes {
        rewritten.extend(lines[next..q.first].iter().map(|l| l.to_string()));
        let quoted = lines[q.first..q.end].join("\n");
        let printed = filter(&run(q), &q.keep, q.tables);
        if printed.trim().is_empty() {
            mismatches.push(format!(
                "{name}:{}: `{}` printed nothing to quote{}",
                q.line,
                q.command(),
                if q.keep.is_empty() {
                    String::new()
                } else {
                    format!(" (keep {:?})", q.keep)
                }
            ));
        }
        match differences(&quoted, &printed, &q.mask) {
            None => rewritten.extend(lines[q.first..q.end].iter().map(|l| l.to_string())),
            Some(d) => {
                mismatches.push(format!("{name}:{}: `{}`\n{d}", q.line, q.command()));
                rewritten.extend(printed.lines().map(str::to_string));
            }
        }
        next = q.end;
    }
    rewritten.extend(lines[next..].iter().map(|l| l.to_string()));
    let mut text = rewritten.join("\n");
    if page.ends_with('\n') {
        text.push('\n');
    }
    (text, mismatches)
}

/// Runs servoscope with `args` in an empty directory; it must succeed.
fn stdout_of(args: &[String]) -> String {
    let dir = tempfile::tempdir().unwrap();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_servoscope"))
        .args(args)
        .current_dir(dir.path())
        .output()
        .expect("binary runs");
    assert!(
        o.status.success(),
        "servoscope {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout).expect("UTF-8 output")
}

#[test]
fn the_docs_quote_what_the_binary_prints() {
    let bless = std::env::var_os("SERVOSCOPE_BLESS").is_some();
    let mut cache: HashMap<Vec<String>, String> = HashMap::new();
    let mut all = Vec::new();
    let mut count = 0;
    let started = Instant::now();
    for path in pages() {
        let page = std::fs::read_to_string(&path).unwrap();
        let name = path
            .strip_prefix(env!("CARGO_MANIFEST_DIR"))
            .unwrap()
            .display()
            .to_string();
        let mut run = |q: &Quote| -> String {
            count += 1;
            cache
                .entry(q.args.clone())
                .or_insert_with(|| {
                    let t = Instant::now();
                    let out = stdout_of(&q.args);
                    eprintln!("{:6.1} s  {}", t.elapsed().as_secs_f64(), q.command());
                    out
                })
                .clone()
        };
        let (text, mismatches) = check_page(&name, &page, &mut run);
        if bless && text != page {
            std::fs::write(&path, text).unwrap();
        }
        all.extend(mismatches);
    }
    eprintln!(
        "{count} quoted blocks, {} commands, {:.1} s",
        cache.len(),
        started.elapsed().as_secs_f64()
    );
    assert!(count > 0, "no quoted blocks found");
    assert!(
        bless || all.is_empty(),
        "{} quoted blocks differ from the binary (re-bless with SERVOSCOPE_BLESS=1 if the change is meant):\n{}",
        all.len(),
        all.join("\n")
    );
}

/// The check itself: a page whose blocks are what the binary printed passes; change one
/// number of it and it fails; change a timing and it still passes.
#[test]
fn the_docs_check_fails_when_one_number_changes() {
    if std::env::var_os("SERVOSCOPE_BLESS").is_some() {
        return; // the page is being rewritten beside this test
    }
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/han2024.md");
    let page = std::fs::read_to_string(path).unwrap();
    let qs = quotes(&page).unwrap();
    assert!(!qs.is_empty());
    let lines: Vec<&str> = page.lines().collect();
    // The binary "prints" what the original page quotes.
    let printed: HashMap<usize, String> = qs
        .iter()
        .map(|q| (q.line, lines[q.first..q.end].join("\n")))
        .collect();
    let mut fake = |q: &Quote| printed[&q.line].clone();
    assert!(check_page("han2024.md", &page, &mut fake).1.is_empty());

    // Change the first digit of the first row of the first quoted table (Fig. 5: the
    // analytic estimator's RMSD).
    let q = &qs[0];
    let row = (q.first + 1..q.end)
        .find(|&k| is_rule(lines[k - 1]))
        .expect("a quoted table");
    let at = lines[row]
        .find(|c: char| c.is_ascii_digit())
        .expect("a number in the row");
    let mut changed_line = lines[row].to_string();
    let old = changed_line.as_bytes()[at];
    let new = if old == b'9' { '8' } else { (old + 1) as char };
    changed_line.replace_range(at..=at, &new.to_string());
    let mut mutated: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
    mutated[row] = changed_line;
    let mutated = mutated.join("\n") + "\n";
    let (rewritten, mismatches) = check_page("han2024.md", &mutated, &mut fake);
    assert_eq!(mismatches.len(), 1, "{mismatches:?}");
    assert!(
        mismatches[0].contains(&format!(":{}:", q.line)),
        "{mismatches:?}"
    );
    assert_eq!(rewritten, page, "blessing restores the printed block");
}

#[test]
fn the_docs_check_hides_timings_and_alignment_only() {
    let printed = "controller  final px  step µs med  speed\n\
                   ----------  --------  -----------  -----\n\
                   ibvs           0.027         12.5   310x\n\
                   wall 1.5 s wall, fitted in 0.93 s, 250 µs a step, settle 1.97 s\n";
    let timings = "controller  final px  step µs med   speed\n\
                   ----------  --------  -----------  ------\n\
                   ibvs           0.027       1012.5  3100x\n\
                   wall 2.5 s wall, fitted in 1.93 s, 90 µs a step, settle 1.97 s\n";
    assert_eq!(differences(printed, timings, &[]), None);
    let number = printed.replace("0.027", "0.028");
    assert!(differences(printed, &number, &[]).is_some());
    let settle = printed.replace("settle 1.97", "settle 1.98");
    assert!(differences(printed, &settle, &[]).is_some());
    let extra = printed.replace("ibvs  ", "ibvs2 ");
    assert!(differences(printed, &extra, &[]).is_some());
    let more = format!("{printed}ibvs_kf  0.030  11.0  300x\n");
    assert!(differences(printed, &more, &[]).is_some());
    // `mask` hides a column by its header.
    let final_px = printed.replace("0.027", "0.028");
    assert_eq!(
        differences(printed, &final_px, &["final px".to_string()]),
        None
    );
    // `keep` quotes the matching rows with their table's header.
    let kept = filter(printed, &["ibvs".to_string()], false);
    assert_eq!(kept.lines().count(), 3, "{kept}");
    assert_eq!(filter(printed, &[], true), kept);
}

#[test]
fn a_bad_docs_marker_is_reported() {
    for (page, why) in [
        (
            "<!-- check: experiment table3 -->\n```text\n```\n",
            "servoscope ARGS",
        ),
        ("<!-- check: servoscope scenes -->\nx\n", "```text"),
        (
            "<!-- check: servoscope scenes -->\n```text\nx\n",
            "not closed",
        ),
        (
            "<!-- check: servoscope scenes | sort -->\n```text\n```\n",
            "unknown option",
        ),
    ] {
        let e = quotes(page).unwrap_err();
        assert!(e.contains(why), "{e}");
    }
    assert_eq!(
        split_args(r#"compare x --external-cmd "python3 a.py""#),
        ["compare", "x", "--external-cmd", "python3 a.py"]
    );
}
