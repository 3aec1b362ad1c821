//! Codec tests on byte fixtures: every example of docs/protocols.md §1.4 and
//! §1.13, the PP transcript of §1.7, and the malformed cases the driver must
//! refuse.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use super::*;

fn frames(bytes: &[u8]) -> Vec<Vec<u8>> {
    let mut framer = Framer::new();
    framer.push(bytes);
    let mut out = Vec::new();
    while let Some(frame) = framer.next_frame() {
        out.push(frame.unwrap().to_vec());
    }
    out
}

/// §1.3: the sums of the two status lines every driver sees.
#[test]
fn status_sums_are_p_and_b() {
    assert_eq!(checksum(b"00"), b'P');
    assert_eq!(checksum(b"99"), b'b');
    assert_eq!(checksum(b"0E"), b'e');
}

/// §1.4: the spec's examples of the 2-, 3- and 4-character encodings.
#[test]
fn spec_encoding_examples_round_trip() {
    for (value, text) in [(1234u32, &b"CB"[..]), (5432, b"1Dh"), (16_000_000, b"m2@0")] {
        assert_eq!(decode(text).unwrap(), value);
        let mut out = Vec::new();
        encode(value, text.len(), &mut out);
        assert_eq!(out, text);
    }
    assert_eq!(decode(b"0N90").unwrap(), 123_456);
    assert_eq!(decode(b"0GL").unwrap(), 1500);
    assert_eq!(decode(b"0GN").unwrap(), 1502);
    assert_eq!(decode(b"001").unwrap(), 1);
}

#[test]
fn characters_outside_the_alphabet_and_bad_widths_are_refused() {
    assert_eq!(decode(b"0/"), Err(CodecError::BadChar(b'/')));
    assert_eq!(decode(b"0p"), Err(CodecError::BadChar(b'p')));
    assert_eq!(decode(b""), Err(CodecError::BadWidth(0)));
    assert_eq!(decode(b"00000"), Err(CodecError::BadWidth(5)));
    assert_eq!(decode(b"oooo").unwrap(), 0xFF_FFFF);
}

/// §1.13 (a): `QT` and its reply, byte for byte.
#[test]
fn example_a_quit() {
    let mut request = Vec::new();
    Command::Quit.encode(&mut request);
    assert_eq!(request, [0x51, 0x54, 0x0A]);
    let reply = [0x51, 0x54, 0x0A, 0x30, 0x30, 0x50, 0x0A, 0x0A];
    let messages = frames(&reply);
    assert_eq!(messages.len(), 1);
    let frame = parse_frame(&messages[0]).unwrap();
    assert_eq!(frame.echo, b"QT");
    assert!(frame.status.is_ok());
    assert!(frame.answers(b"QT"));
    assert_eq!(frame.lines().count(), 0);
}

const PP_TRANSCRIPT: &[u8] = b"PP\n00P\nMODL:UTM-30LX-EW;I\nDMIN:23;7\nDMAX:60000;J\nARES:1440;^\nAMIN:0;?\nAMAX:1080;Z\nAFRT:540;0\nSCAN:2400;U\n\n";

/// §1.13 (b) / §1.7: the PP transcript of a UTM-30LX-EW, with the `;` form of
/// the sum.
#[test]
fn example_b_parameters() {
    let mut request = Vec::new();
    Command::Parameters.encode(&mut request);
    assert_eq!(request, b"PP\n");
    let messages = frames(PP_TRANSCRIPT);
    assert_eq!(messages.len(), 1);
    let frame = parse_frame(&messages[0]).unwrap();
    assert!(frame.status.is_ok());
    assert_eq!(
        param_line(b"DMIN:23;7").unwrap(),
        (&b"DMIN"[..], &b"23"[..])
    );
    let params = SensorParams::from_frame(&frame).unwrap();
    assert_eq!(
        params,
        SensorParams {
            model: "UTM-30LX-EW".into(),
            dmin_mm: 23,
            dmax_mm: 60_000,
            ares: 1440,
            amin: 0,
            amax: 1080,
            afrt: 540,
            scan_rpm: 2400,
        }
    );
    assert_eq!(params.scan_period_ns(), 25_000_000);
    assert!((params.step_angle_rad(0) + 135f64.to_radians()).abs() < 1e-12);
    assert!((params.step_angle_rad(1080) - 135f64.to_radians()).abs() < 1e-12);
    assert_eq!(params.angle_step(0.0), 540);
    assert_eq!(params.angle_step(-10.0), 0);
}

#[test]
fn parameter_lines_with_a_wrong_sum_or_missing_keys_are_refused() {
    assert!(matches!(
        param_line(b"DMIN:23;8"),
        Err(CodecError::Checksum { .. })
    ));
    // urg_library's second form: the sum over the text including ';'.
    let mut line = b"DMIN:23;".to_vec();
    line.push(checksum(&line));
    assert_eq!(param_line(&line).unwrap(), (&b"DMIN"[..], &b"23"[..]));
    let without_scan =
        b"PP\n00P\nDMIN:23;7\nDMAX:60000;J\nARES:1440;^\nAMIN:0;?\nAMAX:1080;Z\nAFRT:540;0\n\n";
    let messages = frames(without_scan);
    let frame = parse_frame(&messages[0]).unwrap();
    assert!(SensorParams::from_frame(&frame).is_err());
}

/// §1.13 (c): the time-adjust handshake.
#[test]
fn example_c_time_adjust() {
    let mut request = Vec::new();
    for mode in [TimeAdjust::Enter, TimeAdjust::Read, TimeAdjust::Leave] {
        Command::TimeAdjust(mode).encode(&mut request);
    }
    assert_eq!(request, b"TM0\nTM1\nTM2\n");
    let messages = frames(b"TM0\n00P\n\nTM1\n00P\n0N90W\n\nTM2\n00P\n\n");
    assert_eq!(messages.len(), 3);
    let tm1 = parse_frame(&messages[1]).unwrap();
    assert!(tm1.answers(b"TM1") && tm1.status.is_ok());
    let line = tm1.lines().next().unwrap();
    assert_eq!(decode(checked_line(line).unwrap()).unwrap(), 123_456);
    assert_eq!(
        Command::parse(b"TM1").unwrap(),
        Command::TimeAdjust(TimeAdjust::Read)
    );
}

fn full_scan() -> ScanRequest {
    ScanRequest {
        start: 0,
        end: 1080,
        cluster: 1,
        skip: 0,
        scans: 0,
    }
}

/// §1.13 (d): the continuous full-range request, its acknowledgement and a
/// data frame of 50 full lines and one of 43 characters.
#[test]
fn example_d_streaming() {
    let mut request = Vec::new();
    Command::StreamDistances(full_scan()).encode(&mut request);
    assert_eq!(request, b"MD0000108001000\n");
    assert_eq!(
        Command::parse(b"MD0000108001000").unwrap(),
        Command::StreamDistances(full_scan())
    );
    assert_eq!(full_scan().values(), 1081);

    let values: Vec<u32> = (0..1081u32).map(|i| 20 + i * 37 % 60_000).collect();
    let mut bytes = b"MD0000108001000\n00P\n\nMD0000108001000\n99b\n".to_vec();
    encode_scan_body(16_000_000, &values, 3, &mut bytes);
    bytes.push(b'\n');
    let messages = frames(&bytes);
    assert_eq!(messages.len(), 2);
    let ack = parse_frame(&messages[0]).unwrap();
    assert!(ack.status.is_ok() && ack.answers(b"MD"));
    let data = parse_frame(&messages[1]).unwrap();
    assert_eq!(data.status, Status::DATA);
    let lengths: Vec<usize> = data.lines().map(<[u8]>::len).collect();
    assert_eq!(lengths.len(), 1 + 51);
    assert_eq!(lengths[0], 5);
    assert!(lengths[1..51].iter().all(|&n| n == 65));
    assert_eq!(lengths[51], 44);
    let mut out = Vec::new();
    assert_eq!(decode_scan(&data, 3, 1081, &mut out).unwrap(), 16_000_000);
    assert_eq!(out, values);
}

/// §1.13 (e): the synthetic single scan around the front; the third value is
/// error code 1 (no object), which is below DMIN and never a range.
#[test]
fn example_e_single_scan_with_an_error_code() {
    let request = ScanRequest {
        start: 539,
        end: 541,
        cluster: 1,
        skip: 0,
        scans: 1,
    };
    let mut bytes = Vec::new();
    Command::LaserOn.encode(&mut bytes);
    Command::GetDistances(request).encode(&mut bytes);
    assert_eq!(bytes, b"BM\nGD0539054101\n");
    assert_eq!(
        Command::parse(b"GD0539054101").unwrap(),
        Command::GetDistances(request)
    );

    let messages = frames(b"GD0539054101\n00P\n0N90W\n0GL0GN001I\n\n");
    let frame = parse_frame(&messages[0]).unwrap();
    let mut out = Vec::new();
    assert_eq!(decode_scan(&frame, 3, 3, &mut out).unwrap(), 123_456);
    assert_eq!(out, [1500, 1502, 1]);
    let pp = frames(PP_TRANSCRIPT);
    let params = SensorParams::from_frame(&parse_frame(&pp[0]).unwrap()).unwrap();
    assert_eq!(
        Distance::classify(1500, &params),
        Distance::Range { mm: 1500 }
    );
    assert_eq!(Distance::classify(1, &params), Distance::Error { code: 1 });
    assert_eq!(
        Distance::classify(22, &params),
        Distance::Error { code: 22 }
    );
    assert_eq!(Distance::classify(23, &params), Distance::Range { mm: 23 });
    assert_eq!(
        Distance::classify(60_001, &params),
        Distance::TooFar { mm: 60_001 }
    );
}

/// A value that straddles two lines decodes from the characters of both.
#[test]
fn a_value_split_across_a_line_break_decodes() {
    // 22 values × 3 = 66 characters: value 21 has 1 character on line 1 and 2
    // on line 2.
    let values: Vec<u32> = (0..22).map(|i| 1000 + i * 1111).collect();
    let mut bytes = b"MD0000002101000\n99b\n".to_vec();
    encode_scan_body(5, &values, 3, &mut bytes);
    let lines: Vec<&[u8]> = bytes.split(|&b| b == b'\n').collect();
    assert_eq!(lines[3].len(), 65);
    assert_eq!(lines[4].len(), 3);
    bytes.push(b'\n');
    let messages = frames(&bytes);
    let mut out = Vec::new();
    decode_scan(&parse_frame(&messages[0]).unwrap(), 3, 22, &mut out).unwrap();
    assert_eq!(out, values);
}

fn scan_bytes(values: &[u32]) -> Vec<u8> {
    let mut bytes = b"MD0000108001000\n99b\n".to_vec();
    encode_scan_body(77, values, 3, &mut bytes);
    bytes
}

#[test]
fn a_wrong_data_sum_a_short_line_or_a_wrong_count_is_refused() {
    let values: Vec<u32> = (0..1081).map(|i| 100 + i).collect();
    let good = scan_bytes(&values);
    let decode_bytes = |bytes: &[u8]| {
        let mut framed = bytes.to_vec();
        framed.push(b'\n');
        let mut framer = Framer::new();
        framer.push(&framed);
        let message = framer.next_frame().unwrap().unwrap().to_vec();
        let frame = parse_frame(&message).unwrap();
        let mut out = Vec::new();
        decode_scan(&frame, 3, 1081, &mut out).map(|_| out)
    };
    assert_eq!(decode_bytes(&good).unwrap(), values);

    // One payload character changed: the line's sum no longer matches.
    let mut corrupt = good.clone();
    corrupt[40] = if corrupt[40] == b'0' { b'1' } else { b'0' };
    assert!(matches!(
        decode_bytes(&corrupt),
        Err(CodecError::Checksum { .. })
    ));

    // A line cut short, with a correct sum: not 64 characters before the last.
    let lines: Vec<&[u8]> = good.split(|&b| b == b'\n').collect();
    let mut truncated = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        if i == 10 {
            truncated.extend_from_slice(&line[..30]);
            truncated.push(checksum(&line[..30]));
        } else {
            truncated.extend_from_slice(line);
        }
        if i + 1 < lines.len() {
            truncated.push(b'\n');
        }
    }
    assert!(matches!(
        decode_bytes(&truncated),
        Err(CodecError::ShortLine(30))
    ));

    // Fewer values than requested.
    let short = scan_bytes(&values[..1000]);
    assert!(matches!(
        decode_bytes(&short),
        Err(CodecError::Count {
            got: 1000,
            expected: 1081
        })
    ));
    // More values than requested.
    let long: Vec<u32> = (0..1100).collect();
    assert!(matches!(
        decode_bytes(&scan_bytes(&long)),
        Err(CodecError::Count { .. })
    ));
    // A bad time stamp sum.
    let mut stamp = good.clone();
    let at = b"MD0000108001000\n99b\n".len() + 4;
    stamp[at] = stamp[at].wrapping_add(1);
    assert!(decode_bytes(&stamp).is_err());
}

#[test]
fn status_lines_are_checked_and_scip1_is_recognised() {
    assert!(matches!(
        parse_frame(b"QT\n00Q"),
        Err(CodecError::Checksum { .. })
    ));
    assert!(matches!(parse_frame(b"QT"), Err(CodecError::NoStatus)));
    assert!(matches!(
        parse_frame(b"QT\n00"),
        Err(CodecError::BadStatus(_))
    ));
    let scip1 = parse_frame(b"QT\nE").unwrap();
    assert_eq!(scip1.status, Status::Scip1(b'E'));
    let tm = parse_frame(b"QT\n0Ee").unwrap();
    assert_eq!(tm.status, Status::TIME_ADJUST_MODE);
    let mut line = Vec::new();
    Status::DATA.encode(&mut line);
    assert_eq!(line, b"99b");
}

#[test]
fn the_framer_resumes_across_pushes_skips_stray_newlines_and_bounds_garbage() {
    let mut framer = Framer::new();
    let bytes = b"\n\nQT\n00P\n\nPP\r\n00P\r\n\r\n";
    // One byte at a time: the terminator may be split over two reads.
    let mut got = Vec::new();
    for b in bytes {
        framer.push(&[*b]);
        while let Some(frame) = framer.next_frame() {
            got.push(frame.unwrap().to_vec());
        }
    }
    assert_eq!(got, vec![b"QT\n00P".to_vec(), b"PP\n00P".to_vec()]);
    assert_eq!(framer.pending(), 0);

    // Garbage without terminator: dropped once it exceeds the bound.
    let garbage = vec![b'x'; MAX_FRAME + 10];
    framer.push(&garbage);
    assert_eq!(framer.next_frame(), Some(Err(CodecError::Overflow)));
    assert_eq!(framer.pending(), 0);
    framer.push(b"QT\n00P\n\n");
    assert_eq!(framer.next_frame(), Some(Ok(&b"QT\n00P"[..])));
}

#[test]
fn every_command_parses_back_and_tags_split() {
    let commands = [
        Command::Scip2,
        Command::Version,
        Command::Parameters,
        Command::Status,
        Command::LaserOn,
        Command::Quit,
        Command::Reset,
        Command::TimeAdjust(TimeAdjust::Enter),
        Command::StreamDistances(ScanRequest {
            start: 44,
            end: 725,
            cluster: 3,
            skip: 1,
            scans: 5,
        }),
    ];
    for command in commands {
        let mut line = Vec::new();
        command.encode(&mut line);
        assert_eq!(line.pop(), Some(b'\n'));
        assert_eq!(Command::parse(&line).unwrap(), command, "{}", show(&line));
        assert!(line.starts_with(command.name()));
    }
    assert_eq!(split_tag(b"QT;probe"), (&b"QT"[..], Some(&b"probe"[..])));
    assert!(Command::parse(b"MD00001080010").is_err());
    assert!(Command::parse(b"MDx000108001000").is_err());
    assert!(Command::parse(b"ZZ").is_err());
}

#[test]
fn cluster_counts_round_up() {
    let r = ScanRequest {
        start: 0,
        end: 1080,
        cluster: 2,
        skip: 0,
        scans: 0,
    };
    assert_eq!(r.values(), 541);
}
