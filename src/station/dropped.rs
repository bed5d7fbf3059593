//! Files dropped on the window: what each one is, or why the station cannot open it, before
//! anything is replaced. A session (`.json`), a Carmen or DP-SLAM log (plain or gzip) and an MCAP
//! recording open as File → Open opens them; anything else is refused with the reason.

use std::io::Read;
use std::path::Path;

use super::source::FileKind;
use crate::logs::detect_format;

/// What the station opens, for messages.
pub const OPENS: &str = "the station opens sessions (.json), Carmen / DP-SLAM logs (.clf, .log, .gz) and MCAP recordings (.mcap)";

/// Bytes looked at to recognise a log (its first lines).
const SNIFF_BYTES: usize = 64 * 1024;

/// Names a few common file kinds by their first bytes, for the refusal message.
fn known_other(head: &[u8]) -> Option<&'static str> {
    const KINDS: &[(&[u8], &str)] = &[
        (b"\x89PNG", "a PNG image"),
        (b"%PDF", "a PDF document"),
        (b"\xff\xd8\xff", "a JPEG image"),
        (b"II*\0", "a TIFF image"),
        (b"MM\0*", "a TIFF image"),
        (b"GIF8", "a GIF image"),
        (b"PK\x03\x04", "a ZIP archive"),
        (b"\x7fELF", "a program"),
        (b"#ROSBAG", "a ROS 1 bag (convert it to MCAP first)"),
        (
            b"SQLite format 3\0",
            "an SQLite database (a ROS 2 .db3 bag? record it as MCAP)",
        ),
    ];
    KINDS
        .iter()
        .find(|(magic, _)| head.starts_with(magic))
        .map(|(_, what)| *what)
}

/// True when the first lines hold a Carmen or DP-SLAM keyword (comments and blank lines skipped).
fn looks_like_log(text: &[u8]) -> bool {
    String::from_utf8_lossy(text)
        .lines()
        .take(200)
        .filter_map(|l| l.split_whitespace().next())
        .filter(|k| !k.starts_with('#'))
        .any(|k| detect_format(k).is_some())
}

/// What `path` is, or why the station will not open it (a sentence naming the problem).
pub fn classify(path: &Path) -> Result<FileKind, String> {
    let meta = std::fs::metadata(path).map_err(|e| e.to_string())?;
    if meta.is_dir() {
        return Err(format!("it is a folder; {OPENS}"));
    }
    if meta.len() == 0 {
        return Err("the file is empty".into());
    }
    let mut head = Vec::with_capacity(SNIFF_BYTES);
    std::fs::File::open(path)
        .and_then(|f| f.take(SNIFF_BYTES as u64).read_to_end(&mut head))
        .map_err(|e| e.to_string())?;
    if head.starts_with(b"\x89MCAP") {
        return Ok(FileKind::Mcap);
    }
    if head.iter().find(|b| !b.is_ascii_whitespace()) == Some(&b'{') {
        return Ok(FileKind::Session);
    }
    if head.starts_with(&[0x1f, 0x8b]) {
        // Gzip: a Carmen log if what it holds starts like one.
        let mut text = Vec::new();
        let read = flate2::read::GzDecoder::new(head.as_slice())
            .take(SNIFF_BYTES as u64)
            .read_to_end(&mut text);
        // The sniffed head is cut mid-stream: an "unexpected end" after some text is fine.
        if read.is_err() && text.is_empty() {
            return Err("it is gzip-compressed but does not decompress".into());
        }
        return if looks_like_log(&text) {
            Ok(FileKind::Log)
        } else {
            Err(format!(
                "it is gzip-compressed but holds no Carmen or DP-SLAM log lines; {OPENS}"
            ))
        };
    }
    if let Some(what) = known_other(&head) {
        return Err(format!("it is {what}; {OPENS}"));
    }
    if looks_like_log(&head) {
        return Ok(FileKind::Log);
    }
    if std::str::from_utf8(&head).is_err() && head.contains(&0) {
        return Err(format!(
            "it is a binary file of a kind the station does not know; {OPENS}"
        ));
    }
    Err(format!(
        "it is a text file without Carmen (FLASER, ODOM, …) or DP-SLAM (Odometry, Laser) lines; {OPENS}"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sessions_logs_and_recordings_are_told_apart_and_the_rest_refused_with_a_reason() {
        let dir = tempfile::tempdir().unwrap();
        let put = |name: &str, bytes: &[u8]| {
            let p = dir.path().join(name);
            std::fs::write(&p, bytes).unwrap();
            p
        };
        let session = put("s.json", b"  {\"format\": \"rescue-station-session\"}");
        assert_eq!(classify(&session), Ok(FileKind::Session));
        let log = put(
            "a.clf",
            b"# a comment\nPARAM robot_x 0\nFLASER 3 1 1 1 0 0 0 0 0 0 1.0 h 1.0\n",
        );
        assert_eq!(classify(&log), Ok(FileKind::Log));
        let dp = put("loop5.log", b"Odometry 0 0 0\nLaser 3 1 1 1\n");
        assert_eq!(classify(&dp), Ok(FileKind::Log));
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        std::io::Write::write_all(&mut gz, b"ODOM 0 0 0 0 0 0 1.0 h 1.0\n").unwrap();
        let gz = put("b.gz", &gz.finish().unwrap());
        assert_eq!(classify(&gz), Ok(FileKind::Log));
        let mcap = put("r.mcap", b"\x89MCAP0\r\n rest");
        assert_eq!(classify(&mcap), Ok(FileKind::Mcap));

        for (name, bytes, says) in [
            ("map.png", &b"\x89PNG\r\n\x1a\nxxxx"[..], "a PNG image"),
            ("brief.pdf", b"%PDF-1.7 ...", "a PDF document"),
            ("notes.txt", b"hello\nworld\n", "text file without Carmen"),
            ("blob.bin", b"\x00\x01\x02\xff\xfe", "binary file"),
            ("empty.clf", b"", "empty"),
            ("old.bag", b"#ROSBAG V2.0\n", "ROS 1 bag"),
        ] {
            let p = put(name, bytes);
            let e = classify(&p).unwrap_err();
            assert!(e.contains(says), "{name}: {e}");
        }
        assert!(classify(dir.path()).unwrap_err().contains("folder"));
        assert!(classify(&dir.path().join("missing.json")).is_err());
    }
}
