//! DICOM CT series: a folder of single-frame slices → one [`Volume<i16>`] in Hounsfield units with a
//! RAS+ world affine, as dcm2niix would make it.
//!
//! - Files are grouped by SeriesInstanceUID. A folder with several series is an error that lists them;
//!   [`read_series_uid`] picks one. Files that are not DICOM (or lack image geometry) are skipped and
//!   counted.
//! - Slices are sorted by their ImagePositionPatient projected on the normal of
//!   ImageOrientationPatient (never by file name or InstanceNumber). The slice step is the mean
//!   difference of those positions; spacings that vary by more than 1 % (or 0.01 mm) are an error, which
//!   says "missing slices" when the gaps are whole multiples of the usual step.
//! - Gantry tilt (positions that step off the normal) is an error: the grid would be sheared, and
//!   dcm2niix resamples such series, which this reader does not.
//! - Pixel values get each slice's RescaleSlope/RescaleIntercept, rounded to i16 like the NIfTI reader.
//! - DICOM's patient coordinates are LPS; the affine is converted to RAS by negating its first two rows.
//!   Voxel `(i, j, k)` is column `i`, row `j` of the `k`-th slice along the normal.
//! - Old files are read too, and what was assumed is listed in [`DicomReport::assumptions`]: a file
//!   without the 128-byte preamble and the file meta group (a bare data set, as old scanners and some
//!   archives write them) is read as implicit VR little endian, or explicit VR little endian when its
//!   first element says so; a folder whose only image is one slice without ImagePositionPatient
//!   (or ImageOrientationPatient) is centred on the origin (and axial), as dcm2niix places it with a
//!   warning. Several slices without positions cannot be ordered and are an error; where other
//!   slices have positions, those without are skipped.

use crate::value_stats::ValueStats;
use crate::volume::{Affine, IDENTITY, Volume};
use dicom_object::{DefaultDicomObject, FileMetaTableBuilder, InMemDicomObject, OpenFileOptions, Tag};
use dicom_pixeldata::{ConvertOptions, ModalityLutOption, PixelDecoder};
use serde::Serialize;
use std::path::{Path, PathBuf};

const SERIES_INSTANCE_UID: Tag = Tag(0x0020, 0x000E);
const SERIES_DESCRIPTION: Tag = Tag(0x0008, 0x103E);
const MODALITY: Tag = Tag(0x0008, 0x0060);
const IMAGE_POSITION: Tag = Tag(0x0020, 0x0032);
const IMAGE_ORIENTATION: Tag = Tag(0x0020, 0x0037);
const PIXEL_SPACING: Tag = Tag(0x0028, 0x0030);
const ROWS: Tag = Tag(0x0028, 0x0010);
const COLUMNS: Tag = Tag(0x0028, 0x0011);
const SAMPLES_PER_PIXEL: Tag = Tag(0x0028, 0x0002);
const NUMBER_OF_FRAMES: Tag = Tag(0x0028, 0x0008);
const RESCALE_SLOPE: Tag = Tag(0x0028, 0x1053);
const RESCALE_INTERCEPT: Tag = Tag(0x0028, 0x1052);
const SLICE_THICKNESS: Tag = Tag(0x0018, 0x0050);
const SPACING_BETWEEN_SLICES: Tag = Tag(0x0018, 0x0088);
const GANTRY_TILT: Tag = Tag(0x0018, 0x1120);
const PIXEL_DATA: Tag = Tag(0x7FE0, 0x0010);

/// Relative and absolute tolerances (mm) on slice spacing and on how far positions step off the normal.
const SPACING_REL_TOL: f64 = 0.01;
const SPACING_ABS_TOL: f64 = 0.01;
/// Tolerance on direction cosines agreeing between slices.
const ORIENTATION_TOL: f64 = 1e-4;

/// A DICOM series that could not be read: the folder or file, and what is wrong.
#[derive(Debug, thiserror::Error)]
#[error("{}: {problem}", path.display())]
pub struct DicomError {
    pub path: PathBuf,
    pub problem: String,
}

impl DicomError {
    fn new(path: &Path, problem: impl Into<String>) -> Self {
        DicomError { path: path.to_path_buf(), problem: problem.into() }
    }
}

/// One series found in a folder.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeriesSummary {
    pub series_uid: String,
    pub description: String,
    pub modality: String,
    pub files: usize,
}

/// What a series makes: the volume's geometry and its HU range.
#[derive(Debug, Clone, Serialize)]
pub struct DicomReport {
    pub dir: String,
    pub series_uid: String,
    pub description: String,
    pub modality: String,
    /// Voxel counts along i (columns), j (rows), k (slices).
    pub shape: [usize; 3],
    /// Voxel → RAS+ mm, rows.
    pub affine: Affine,
    /// mm along i, j, k.
    pub spacing: [f64; 3],
    pub axcodes: String,
    /// The distinct (slope, intercept) pairs applied, in slice order.
    pub rescale: Vec<(f64, f64)>,
    pub hu: ValueStats,
    /// Files in the folder that were not slices of any series (not DICOM, or no image geometry).
    pub skipped_files: usize,
    /// Every series in the folder, the chosen one included.
    pub series: Vec<SeriesSummary>,
    /// What the files did not say and the reader assumed (empty for complete modern files).
    pub assumptions: Vec<String>,
}

/// A series read into a volume.
#[derive(Debug, Clone)]
pub struct DicomVolume {
    /// HU, RAS+ world affine, `i` fastest.
    pub volume: Volume<i16>,
    pub series_uid: String,
    pub report: DicomReport,
}

/// The geometry of one slice file, read without its pixel data.
#[derive(Debug, Clone)]
struct SliceInfo {
    path: PathBuf,
    series_uid: String,
    description: String,
    modality: String,
    position: [f64; 3],
    orientation: [f64; 6],
    /// (between rows, between columns), mm.
    pixel_spacing: [f64; 2],
    rows: usize,
    columns: usize,
    thickness: Option<f64>,
    spacing_between: Option<f64>,
    gantry_tilt: Option<f64>,
    /// The file has no file meta group: the transfer syntax it was read with.
    bare: Option<&'static str>,
    /// No ImagePositionPatient (origin assumed) / no ImageOrientationPatient (axial assumed).
    no_position: bool,
    no_orientation: bool,
}

/// Lists the series in `dir`.
pub fn list_series(dir: &Path) -> Result<Vec<SeriesSummary>, DicomError> {
    let (slices, _) = scan(dir)?;
    Ok(summaries(&slices))
}

/// Reads the only series in `dir`; several series are an error that lists them (use
/// [`read_series_uid`] to choose).
pub fn read_series(dir: &Path) -> Result<DicomVolume, DicomError> {
    read_chosen(dir, None)
}

/// Reads the series `series_uid` from `dir`.
pub fn read_series_uid(dir: &Path, series_uid: &str) -> Result<DicomVolume, DicomError> {
    read_chosen(dir, Some(series_uid))
}

/// The report of the volume [`read_series`] makes.
pub fn inspect_dicom(dir: &Path) -> Result<DicomReport, DicomError> {
    read_series(dir).map(|v| v.report)
}

fn summaries(slices: &[SliceInfo]) -> Vec<SeriesSummary> {
    let mut out: Vec<SeriesSummary> = Vec::new();
    for s in slices {
        match out.iter_mut().find(|x| x.series_uid == s.series_uid) {
            Some(x) => x.files += 1,
            None => out.push(SeriesSummary {
                series_uid: s.series_uid.clone(),
                description: s.description.clone(),
                modality: s.modality.clone(),
                files: 1,
            }),
        }
    }
    out.sort_by(|a, b| a.series_uid.cmp(&b.series_uid));
    out
}

fn read_chosen(dir: &Path, uid: Option<&str>) -> Result<DicomVolume, DicomError> {
    let (slices, skipped) = scan(dir)?;
    let series = summaries(&slices);
    let list = || {
        series
            .iter()
            .map(|s| format!("{} ({} files, {:?})", s.series_uid, s.files, s.description))
            .collect::<Vec<_>>()
            .join("; ")
    };
    let chosen = match uid {
        Some(u) => series
            .iter()
            .find(|s| s.series_uid == u)
            .ok_or_else(|| DicomError::new(dir, format!("no series {u} here; the folder holds: {}", list())))?,
        None if series.len() == 1 => &series[0],
        None => {
            return Err(DicomError::new(
                dir,
                format!("{} series in one folder, choose one by SeriesInstanceUID: {}", series.len(), list()),
            ));
        }
    };
    let uid = chosen.series_uid.clone();
    let mut members: Vec<SliceInfo> = slices.into_iter().filter(|s| s.series_uid == uid).collect();
    let geometry = geometry(dir, &mut members)?;
    let [columns, rows, count] = geometry.shape;
    // Reserved once the first slice's pixels are decoded (and match its Rows × Columns), for as many
    // slices as there are files: not from the headers alone, which could claim any size.
    let mut data: Vec<i16> = Vec::new();
    let mut rescale: Vec<(f64, f64)> = Vec::new();
    for s in &members {
        let (values, slope_inter) = read_pixels(s)?;
        if data.is_empty() {
            let voxels = values.len().saturating_mul(count);
            data.try_reserve_exact(voxels).map_err(|e| {
                DicomError::new(dir, format!("{columns}×{rows}×{count} voxels do not fit in memory: {e}"))
            })?;
        }
        if rescale.last() != Some(&slope_inter) {
            rescale.push(slope_inter);
        }
        let (slope, inter) = slope_inter;
        data.extend(values.iter().map(|&v| hu_of(v * slope + inter)));
    }
    let volume = Volume { dims: geometry.shape, affine: geometry.affine, data };
    let report = DicomReport {
        dir: dir.display().to_string(),
        series_uid: uid.clone(),
        description: chosen.description.clone(),
        modality: chosen.modality.clone(),
        shape: volume.dims,
        affine: volume.affine,
        spacing: volume.spacing(),
        axcodes: crate::orient::axcodes(&volume.affine),
        rescale,
        hu: ValueStats::of(volume.data.iter().map(|&v| v as f64)),
        skipped_files: skipped,
        series,
        assumptions: assumptions(&members),
    };
    Ok(DicomVolume { volume, series_uid: uid, report })
}

/// What the series' files left unsaid, as the report's lines.
fn assumptions(members: &[SliceInfo]) -> Vec<String> {
    let mut out = Vec::new();
    let bare = members.iter().filter_map(|s| s.bare).collect::<Vec<_>>();
    if let Some(ts) = bare.first() {
        out.push(format!(
            "{} of {} files have no preamble and no file meta group: read as {ts}",
            bare.len(),
            members.len()
        ));
    }
    if members.iter().any(|s| s.no_position) {
        out.push(
            "no ImagePositionPatient: the slice's centre is assumed at (0, 0, 0) mm, as dcm2niix places it".into(),
        );
    }
    if members.iter().any(|s| s.no_orientation) {
        out.push("no ImageOrientationPatient: axial slices assumed (1\\0\\0\\0\\1\\0)".into());
    }
    if members.len() == 1 && members[0].no_position {
        let s = &members[0];
        let source = if s.spacing_between.is_some() {
            "SpacingBetweenSlices"
        } else if s.thickness.is_some() {
            "SliceThickness"
        } else {
            "neither SliceThickness nor SpacingBetweenSlices: 1 mm assumed"
        };
        out.push(format!("one slice: its thickness from {source}"));
    }
    out
}

fn hu_of(v: f64) -> i16 {
    if v.is_nan() { -1024 } else { v.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16 }
}

/// Reads the header of every file in `dir` (sorted by name, not recursing); returns the slices with
/// image geometry and the number of other files.
fn scan(dir: &Path) -> Result<(Vec<SliceInfo>, usize), DicomError> {
    let entries = std::fs::read_dir(dir).map_err(|e| DicomError::new(dir, format!("cannot list the folder: {e}")))?;
    let mut paths: Vec<PathBuf> = entries.filter_map(|e| e.ok()).map(|e| e.path()).filter(|p| p.is_file()).collect();
    paths.sort();
    let mut slices = Vec::new();
    let mut skipped = 0;
    let mut first_problem: Option<String> = None;
    let mut unpositioned = Vec::new();
    for p in paths {
        match slice_info(&p) {
            Ok(Some(s)) if s.no_position => unpositioned.push(s),
            Ok(Some(s)) => slices.push(s),
            Ok(None) => skipped += 1,
            Err(problem) => {
                skipped += 1;
                first_problem.get_or_insert_with(|| format!("{}: {problem}", p.display()));
            }
        }
    }
    if slices.is_empty() {
        match unpositioned.len() {
            0 => {}
            1 => return Ok((unpositioned, skipped)),
            n => {
                return Err(DicomError::new(
                    dir,
                    format!(
                        "{n} image slices and none has ImagePositionPatient: they cannot be ordered into a volume (first: {})",
                        unpositioned[0].path.display()
                    ),
                ));
            }
        }
    } else {
        skipped += unpositioned.len();
    }
    if slices.is_empty() {
        let why = first_problem.map(|p| format!(" (first problem: {p})")).unwrap_or_default();
        return Err(DicomError::new(dir, format!("no DICOM image slices in the folder{why}")));
    }
    Ok((slices, skipped))
}

/// The geometry of one file; `Ok(None)` for a DICOM file that is not an image slice (no pixel data
/// geometry, e.g. a DICOMDIR or a report), `Err` for a file that is not DICOM or is malformed.
fn slice_info(path: &Path) -> Result<Option<SliceInfo>, String> {
    let (obj, bare) = open(path, true)?;
    let text = |tag: Tag| obj.get(tag).and_then(|e| e.to_str().ok()).map(|s| s.trim().to_string()).unwrap_or_default();
    let floats = |tag: Tag| obj.get(tag).and_then(|e| e.to_multi_float64().ok());
    let float = |tag: Tag| obj.get(tag).and_then(|e| e.to_float64().ok());
    let int = |tag: Tag| obj.get(tag).and_then(|e| e.to_int::<i64>().ok());
    let (Some(rows), Some(columns)) = (int(ROWS), int(COLUMNS)) else {
        return Ok(None);
    };
    let bad = |what: &str| Err(format!("{what} is malformed"));
    let (no_position, no_orientation) = (obj.get(IMAGE_POSITION).is_none(), obj.get(IMAGE_ORIENTATION).is_none());
    let orientation = if no_orientation { Some(vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0]) } else { floats(IMAGE_ORIENTATION) };
    let Some(orientation) = orientation else { return bad("ImageOrientationPatient") };
    let position = if no_position { Some(vec![0.0; 3]) } else { floats(IMAGE_POSITION) };
    let Some(mut position) = position else { return bad("ImagePositionPatient") };
    if position.len() != 3 {
        return bad("ImagePositionPatient");
    }
    if orientation.len() != 6 {
        return bad("ImageOrientationPatient");
    }
    if rows <= 0 || columns <= 0 {
        return bad("Rows/Columns");
    }
    if let Some(frames) = int(NUMBER_OF_FRAMES).filter(|&n| n > 1) {
        return Err(format!("a multi-frame object ({frames} frames): only single-frame slices are supported"));
    }
    if let Some(spp) = int(SAMPLES_PER_PIXEL).filter(|&n| n != 1) {
        return Err(format!("SamplesPerPixel is {spp}: a CT slice must be greyscale"));
    }
    let pixel_spacing = match floats(PIXEL_SPACING) {
        Some(v) if v.len() == 2 && v.iter().all(|&x| x > 0.0 && x.is_finite()) => [v[0], v[1]],
        Some(_) => return bad("PixelSpacing"),
        None => [1.0, 1.0],
    };
    if no_position {
        // The slice's centre at the origin, as dcm2niix places such a slice.
        let half = [(columns - 1) as f64 / 2.0 * pixel_spacing[1], (rows - 1) as f64 / 2.0 * pixel_spacing[0]];
        position = (0..3).map(|d| -(half[0] * orientation[d] + half[1] * orientation[3 + d])).collect();
    }
    Ok(Some(SliceInfo {
        path: path.to_path_buf(),
        series_uid: text(SERIES_INSTANCE_UID),
        description: text(SERIES_DESCRIPTION),
        modality: text(MODALITY),
        position: [position[0], position[1], position[2]],
        orientation: std::array::from_fn(|n| orientation[n]),
        pixel_spacing,
        rows: rows as usize,
        columns: columns as usize,
        thickness: float(SLICE_THICKNESS).filter(|v| *v > 0.0),
        spacing_between: float(SPACING_BETWEEN_SLICES).filter(|v| *v > 0.0),
        gantry_tilt: float(GANTRY_TILT),
        bare,
        no_position,
        no_orientation,
    }))
}

/// Opens a DICOM file: a Part 10 file (preamble, "DICM", file meta group), or else a bare data set
/// (no preamble, no meta) whose first element is a plausible tag, read as implicit VR little endian
/// or, when its first element carries a VR, explicit VR little endian. Returns the transfer syntax
/// assumed for a bare data set. `header` stops before the pixel data (Part 10 files only).
///
/// The file is read into memory and every element length is checked against the bytes left
/// ([`check_element_lengths`]) before dicom-object parses it: its decoder reserves a value's claimed
/// length up front (a 600-byte file claiming a 3 GiB value made it ask for that; found by `fuzz/`
/// target `dicom`).
fn open(path: &Path, header: bool) -> Result<(DefaultDicomObject, Option<&'static str>), String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read: {e}"))?;
    let magic = |at: usize| bytes.get(at..at + 4) == Some(b"DICM".as_slice());
    if magic(128) || magic(0) {
        let start = if magic(128) { 132 } else { 4 };
        let (dataset, syntax) = meta_group_end(&bytes, start)?;
        if let Some((explicit, big)) = match syntax.as_str() {
            IMPLICIT_VR_LE => Some((false, false)),
            "1.2.840.10008.1.2.2" => Some((true, true)), // explicit VR big endian (retired)
            "1.2.840.10008.1.2.1.99" => None,            // deflated: not walked
            _ => Some((true, false)), // explicit VR little endian, and the encapsulated (compressed) syntaxes
        } {
            check_element_lengths(&bytes[dataset..], explicit, big)?;
        }
        // The data set where dicom-object will read it: its meta reader follows the group length
        // (0002,0000), which may end elsewhere than the elements of group 0002 do (a fuzz finding).
        let mut rest = &bytes[if magic(128) { 128 } else { 0 }..];
        if let Ok(meta) = dicom_object::meta::FileMetaTable::from_reader(&mut rest)
            && meta.transfer_syntax() != "1.2.840.10008.1.2.1.99" // deflated: not walked
            && let Some(ts) = dicom_transfer_syntax_registry::TransferSyntaxIndex::get(
                &dicom_transfer_syntax_registry::TransferSyntaxRegistry,
                meta.transfer_syntax(),
            )
        {
            check_lengths_as_parsed(rest, ts, header)?;
        }
        let options = if header { OpenFileOptions::new().read_until(PIXEL_DATA) } else { OpenFileOptions::new() };
        return options.from_reader(&bytes[..]).map(|obj| (obj, None)).map_err(|e| format!("not DICOM: {e}"));
    }
    let not_dicom = || "not DICOM: no DICM magic, and not a plausible bare data set".to_string();
    let Some(ts) = bare_transfer_syntax(&bytes) else { return Err(not_dicom()) };
    let (uid, name) = ts;
    check_element_lengths(&bytes, uid == EXPLICIT_VR_LE, false)?;
    let syntax = if uid == IMPLICIT_VR_LE {
        dicom_transfer_syntax_registry::entries::IMPLICIT_VR_LITTLE_ENDIAN.erased()
    } else {
        dicom_transfer_syntax_registry::entries::EXPLICIT_VR_LITTLE_ENDIAN.erased()
    };
    check_lengths_as_parsed(&bytes, &syntax, false)?;
    let obj = InMemDicomObject::read_dataset_with_ts(&bytes[..], &syntax).map_err(|e| format!("not DICOM: {e}"))?;
    if obj.get(ROWS).is_none() && obj.get(SERIES_INSTANCE_UID).is_none() && obj.get(MODALITY).is_none() {
        return Err(not_dicom());
    }
    // The meta table's SOP UIDs come from the data set where it has them.
    let meta = FileMetaTableBuilder::new()
        .transfer_syntax(uid)
        .media_storage_sop_class_uid("1.2.840.10008.5.1.4.1.1.2")
        .media_storage_sop_instance_uid("2.25.0");
    let obj = obj.with_meta(meta).map_err(|e| format!("a bare DICOM data set whose meta cannot be made: {e}"))?;
    Ok((obj, Some(name)))
}

const UNDEFINED_LENGTH: u32 = 0xFFFF_FFFF;

/// Whether explicit VR gives this element a 2-byte reserved field and a 4-byte length: every VR but
/// the short ones, and (as dicom-parser reads them, like UN) bytes that name no VR at all.
fn long_vr(vr: &[u8]) -> bool {
    !matches!(
        vr,
        b"AE"
            | b"AS"
            | b"AT"
            | b"CS"
            | b"DA"
            | b"DS"
            | b"DT"
            | b"FL"
            | b"FD"
            | b"IS"
            | b"LO"
            | b"LT"
            | b"PN"
            | b"SH"
            | b"SL"
            | b"SS"
            | b"ST"
            | b"TM"
            | b"UI"
            | b"UL"
            | b"US"
    )
}

/// Where the file meta group (group 0002, explicit VR little endian, from `start`) ends, and the
/// transfer syntax UID it names (trimmed of its padding).
fn meta_group_end(bytes: &[u8], start: usize) -> Result<(usize, String), String> {
    let mut at = start;
    let mut syntax = None;
    while bytes.len() >= at + 8 && u16::from_le_bytes([bytes[at], bytes[at + 1]]) == 0x0002 {
        let elem = u16::from_le_bytes([bytes[at + 2], bytes[at + 3]]);
        let (len, head) = if long_vr(&bytes[at + 4..at + 6]) {
            let b = bytes.get(at + 8..at + 12).ok_or("the file meta group ends inside an element")?;
            (u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize, 12)
        } else {
            (u16::from_le_bytes([bytes[at + 6], bytes[at + 7]]) as usize, 8)
        };
        let value = bytes.get(at + head..at + head + len).ok_or_else(|| {
            format!(
                "file meta element (0002,{elem:04X}) claims {len} bytes, {} left",
                bytes.len().saturating_sub(at + head)
            )
        })?;
        if elem == 0x0010 {
            syntax = Some(String::from_utf8_lossy(value).trim_end_matches(['\0', ' ']).to_string());
        }
        at += head + len;
    }
    Ok((at, syntax.ok_or("the file meta group names no transfer syntax (0002,0010)")?))
}

/// Walks a data set's elements (little endian, or big endian for the retired syntax), into sequences
/// and items, and checks that no defined length reaches past the bytes left, in the file and in the
/// sequence or item of defined length that holds the element. Undefined lengths (sequences,
/// encapsulated pixel data) are walked into. Implicit VR needs the dictionary to know a sequence; an
/// implicit sequence of defined length is checked as a whole and walked into as well.
///
/// Group FFFE is read as dicom-parser reads it: (FFFE,E000) is an item, whose content is elements;
/// the delimiters (FFFE,E00D) and (FFFE,E0DD) must have length 0 (the parser reads no value for them
/// inside a sequence and one of their length outside, so any other length puts the two readings
/// apart); every other FFFE tag is a plain element of VR UN (a fuzz finding: read as an item, its
/// value put the walk off the elements that dicom-parser reads, one of which reserved 4 GiB).
fn check_element_lengths(data: &[u8], explicit: bool, big: bool) -> Result<(), String> {
    use dicom_core::dictionary::{DataDictionary, DataDictionaryEntry};
    let dictionary = dicom_object::StandardDataDictionary;
    let mut at = 0usize;
    // Where each enclosing sequence or item of defined length ends, innermost last.
    let mut ends: Vec<usize> = Vec::new();
    let u16_at = |i: usize| {
        let b = [data[i], data[i + 1]];
        if big { u16::from_be_bytes(b) } else { u16::from_le_bytes(b) }
    };
    let u32_at = |i: usize| {
        let b = [data[i], data[i + 1], data[i + 2], data[i + 3]];
        if big { u32::from_be_bytes(b) } else { u32::from_le_bytes(b) }
    };
    loop {
        let end = ends.last().copied().unwrap_or(data.len());
        if end - at < 8 {
            match ends.pop() {
                // What is left of an item too short for an element is the parser's to judge.
                Some(e) => {
                    at = e;
                    continue;
                }
                None => break,
            }
        }
        let (group, elem) = (u16_at(at), u16_at(at + 2));
        // The VR: written (explicit), else the dictionary's (implicit; unknown tags are UN).
        let mut vr = [b'U', b'N'];
        let (len, head, sequence) = if group == 0xFFFE {
            // No VR, a 4-byte length.
            vr = [0, 0];
            let len = u32_at(at + 4);
            if matches!(elem, 0xE00D | 0xE0DD) && len != 0 {
                return Err(format!("delimiter (FFFE,{elem:04X}) has length {len}, not 0"));
            }
            if elem != 0xE000 {
                vr = [b'U', b'N'];
            }
            (len, 8, elem == 0xE000)
        } else if explicit {
            vr = [data[at + 4], data[at + 5]];
            if long_vr(&vr) {
                if end - at < 12 {
                    return Err(format!("element ({group:04X},{elem:04X}) is cut off"));
                }
                (u32_at(at + 8), 12, &vr == b"SQ")
            } else {
                (u16_at(at + 6) as u32, 8, false)
            }
        } else {
            if let Some(e) = dictionary.by_tag(Tag(group, elem)) {
                let name = e.vr().relaxed().to_string();
                if let [a, b] = name.as_bytes() {
                    vr = [*a, *b];
                }
            }
            (u32_at(at + 4), 8, &vr == b"SQ")
        };
        at += head;
        if len == UNDEFINED_LENGTH {
            continue;
        }
        let left = end - at;
        if len as usize > left {
            let whole = if ends.is_empty() { "in the file" } else { "in the sequence or item that holds it" };
            return Err(format!("element ({group:04X},{elem:04X}) claims {len} bytes, {left} left {whole}"));
        }
        // Binary values come in whole numbers: dicom-parser misreads the rest (fuzz findings: a
        // 26-byte FD put it off the element boundaries and onto a length of 775 MB; an implicit UL
        // of odd length, onto 3.5 GB).
        if !sequence {
            let size = match &vr {
                b"FD" | b"OD" | b"SV" | b"UV" | b"OV" => 8,
                b"FL" | b"OF" | b"SL" | b"UL" | b"OL" | b"AT" => 4,
                b"SS" | b"US" | b"OW" => 2,
                _ => 1,
            };
            if len % size != 0 {
                let vr = String::from_utf8_lossy(&vr).into_owned();
                return Err(format!(
                    "element ({group:04X},{elem:04X}) of VR {vr} holds {len} bytes, not a whole number of {size}-byte values"
                ));
            }
            at += len as usize;
        } else {
            ends.push(at + len as usize);
        }
    }
    Ok(())
}

/// The backstop behind [`check_element_lengths`]: dicom-parser's own reader walks the data set
/// token by token, and every length it is about to read a value of (it reserves that much first) is
/// checked against the data set's size before the value is read. Reading with the same parser, this
/// cannot disagree with it about where elements are (the walk above can, on malformed data: two fuzz
/// findings got past it so, with reservations of 4 GiB and 805 MB). Errors of the parser itself are
/// left for the real read to report; `header`: stop at the pixel data, as the header-only read does.
fn check_lengths_as_parsed(
    data: &[u8],
    ts: &dicom_transfer_syntax_registry::TransferSyntax,
    header: bool,
) -> Result<(), String> {
    use dicom_parser::dataset::DataToken;
    use dicom_parser::dataset::read::DataSetReader;
    let size = data.len() as u64;
    let Ok(reader) = DataSetReader::new_with_ts(data, ts) else { return Ok(()) };
    for token in reader {
        let (what, len, pixels) = match token {
            Ok(DataToken::ElementHeader(h)) => {
                (format!("element ({:04X},{:04X})", h.tag.0, h.tag.1), h.len, h.tag == PIXEL_DATA)
            }
            Ok(DataToken::SequenceStart { tag, len }) => {
                (format!("sequence ({:04X},{:04X})", tag.0, tag.1), len, false)
            }
            Ok(DataToken::ItemStart { len }) => ("an item".to_string(), len, false),
            Ok(DataToken::PixelSequenceStart) if header => break,
            Ok(_) => continue,
            Err(_) => break,
        };
        if let Some(n) = len.get()
            && n as u64 > size
        {
            return Err(format!("{what} claims {n} bytes, more than the data set's {size}"));
        }
        if pixels && header {
            break;
        }
    }
    Ok(())
}

const IMPLICIT_VR_LE: &str = "1.2.840.10008.1.2";
const EXPLICIT_VR_LE: &str = "1.2.840.10008.1.2.1";

/// The transfer syntax of a bare data set, judged from its first element: an even group at most
/// 0x0008 (the identifying group every image starts with, or the command/meta groups before it), and
/// either a VR (two upper-case letters, explicit) or a 4-byte length that fits the file (implicit).
fn bare_transfer_syntax(bytes: &[u8]) -> Option<(&'static str, &'static str)> {
    if bytes.len() < 8 {
        return None;
    }
    let group = u16::from_le_bytes([bytes[0], bytes[1]]);
    if !group.is_multiple_of(2) || group > 0x0008 {
        return None;
    }
    if bytes[4].is_ascii_uppercase() && bytes[5].is_ascii_uppercase() {
        return Some((EXPLICIT_VR_LE, "explicit VR little endian"));
    }
    let length = u32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]) as usize;
    (length <= bytes.len() - 8).then_some((IMPLICIT_VR_LE, "implicit VR little endian"))
}

struct Geometry {
    shape: [usize; 3],
    affine: Affine,
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn normalized(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    if n > 0.0 { a.map(|v| v / n) } else { a }
}

/// Checks that the slices form one regular grid, sorts them along the normal, and gives the grid.
fn geometry(dir: &Path, slices: &mut [SliceInfo]) -> Result<Geometry, DicomError> {
    let first = slices[0].clone();
    for s in slices.iter() {
        if (s.rows, s.columns) != (first.rows, first.columns) {
            return Err(DicomError::new(
                &s.path,
                format!("slice is {}×{}, the series' first is {}×{}", s.columns, s.rows, first.columns, first.rows),
            ));
        }
        if s.orientation.iter().zip(&first.orientation).any(|(a, b)| (a - b).abs() > ORIENTATION_TOL) {
            return Err(DicomError::new(
                &s.path,
                format!(
                    "ImageOrientationPatient {:?} differs from the series' {:?}: not one stack",
                    s.orientation, first.orientation
                ),
            ));
        }
        if s.pixel_spacing.iter().zip(&first.pixel_spacing).any(|(a, b)| (a - b).abs() > 1e-4) {
            return Err(DicomError::new(&s.path, "PixelSpacing differs between slices"));
        }
    }
    let row_dir = normalized([first.orientation[0], first.orientation[1], first.orientation[2]]);
    let col_dir = normalized([first.orientation[3], first.orientation[4], first.orientation[5]]);
    let normal = normalized(cross(row_dir, col_dir));
    if dot(normal, normal) < 0.5 {
        return Err(DicomError::new(&first.path, "ImageOrientationPatient has parallel or zero direction cosines"));
    }
    slices.sort_by(|a, b| dot(a.position, normal).total_cmp(&dot(b.position, normal)));
    let along: Vec<f64> = slices.iter().map(|s| dot(s.position, normal)).collect();
    let steps: Vec<f64> = along.windows(2).map(|w| w[1] - w[0]).collect();
    for (n, &d) in steps.iter().enumerate() {
        if d.abs() < SPACING_ABS_TOL {
            return Err(DicomError::new(
                dir,
                format!(
                    "two slices at the same position {:.3} mm along the normal ({} and {}): several acquisitions in one series?",
                    along[n],
                    slices[n].path.display(),
                    slices[n + 1].path.display()
                ),
            ));
        }
    }
    let step = if steps.is_empty() {
        first.spacing_between.or(first.thickness).unwrap_or(1.0)
    } else {
        (along[along.len() - 1] - along[0]) / steps.len() as f64
    };
    if !steps.is_empty() {
        let mut sorted = steps.clone();
        sorted.sort_by(f64::total_cmp);
        let usual = sorted[0];
        let tol = |d: f64| SPACING_ABS_TOL.max(SPACING_REL_TOL * d);
        if sorted[sorted.len() - 1] - usual > tol(usual) {
            let gaps: Vec<String> = steps
                .iter()
                .enumerate()
                .filter(|(_, d)| (**d - usual) > tol(usual))
                .map(|(n, d)| format!("{d:.3} mm after {:.3}", along[n]))
                .collect();
            let whole = steps.iter().all(|d| {
                let m = (d / usual).round();
                (d - m * usual).abs() <= tol(usual) * m
            });
            let problem = if whole {
                format!(
                    "missing slices: the usual spacing is {usual:.3} mm but there are gaps of {} ({} slices present)",
                    gaps.join(", "),
                    slices.len()
                )
            } else {
                format!(
                    "uneven slice spacing: from {usual:.3} to {:.3} mm ({}); resample or split the series first",
                    sorted[sorted.len() - 1],
                    gaps.join(", ")
                )
            };
            return Err(DicomError::new(dir, problem));
        }
        // Gantry tilt: the positions step off the normal.
        let total = std::array::from_fn::<f64, 3, _>(|d| slices[slices.len() - 1].position[d] - first_pos(slices)[d]);
        let off: [f64; 3] = std::array::from_fn(|d| total[d] - dot(total, normal) * normal[d]);
        let off_mm = dot(off, off).sqrt();
        if off_mm > SPACING_ABS_TOL.max(SPACING_REL_TOL * step) * steps.len() as f64 {
            let angle = (off_mm / dot(total, normal).abs()).atan().to_degrees();
            let stated = first.gantry_tilt.map(|t| format!(", GantryDetectorTilt {t}°")).unwrap_or_default();
            return Err(DicomError::new(
                dir,
                format!(
                    "gantry tilt: slice positions step {angle:.2}° off the slice normal{stated}; the grid would be sheared (dcm2niix resamples such series, this reader does not)"
                ),
            ));
        }
    }
    // LPS affine: column i along the row direction (spacing between columns), j along the column
    // direction (spacing between rows), k along the normal.
    let origin = first_pos(slices);
    let cols = [row_dir.map(|v| v * first.pixel_spacing[1]), col_dir.map(|v| v * first.pixel_spacing[0])];
    let kcol = if slices.len() > 1 {
        let last = slices[slices.len() - 1].position;
        std::array::from_fn(|d| (last[d] - origin[d]) / (slices.len() - 1) as f64)
    } else {
        normal.map(|v| v * step)
    };
    let mut affine = IDENTITY;
    for r in 0..3 {
        affine[r][0] = cols[0][r];
        affine[r][1] = cols[1][r];
        affine[r][2] = kcol[r];
        affine[r][3] = origin[r];
    }
    // LPS → RAS
    for row in affine.iter_mut().take(2) {
        for v in row.iter_mut() {
            *v = -*v;
        }
    }
    Ok(Geometry { shape: [first.columns, first.rows, slices.len()], affine })
}

fn first_pos(slices: &[SliceInfo]) -> [f64; 3] {
    slices[0].position
}

/// The stored pixel values of one slice (row-major: column index fastest) and its rescale.
fn read_pixels(s: &SliceInfo) -> Result<(Vec<f64>, (f64, f64)), DicomError> {
    let err = |what: String| DicomError::new(&s.path, what);
    let (obj, _) = open(&s.path, false).map_err(|e| err(format!("cannot read: {e}")))?;
    let float = |tag: Tag| obj.get(tag).and_then(|e| e.to_float64().ok());
    let slope = float(RESCALE_SLOPE).filter(|v| v.is_finite() && *v != 0.0).unwrap_or(1.0);
    let inter = float(RESCALE_INTERCEPT).filter(|v| v.is_finite()).unwrap_or(0.0);
    let decoded = obj.decode_pixel_data().map_err(|e| err(format!("cannot decode the pixel data: {e}")))?;
    let options = ConvertOptions::new().with_modality_lut(ModalityLutOption::None);
    let values: Vec<f64> =
        decoded.to_vec_with_options(&options).map_err(|e| err(format!("cannot convert the pixel data: {e}")))?;
    if s.rows.checked_mul(s.columns) != Some(values.len()) {
        let expected = s.rows as u128 * s.columns as u128;
        return Err(err(format!("pixel data holds {} values, Rows × Columns is {expected}", values.len())));
    }
    Ok((values, (slope, inter)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn slice(z: f64, x_shift: f64) -> SliceInfo {
        SliceInfo {
            path: PathBuf::from(format!("s{z}")),
            series_uid: "1.2.3".into(),
            description: String::new(),
            modality: "CT".into(),
            position: [-100.0 + x_shift, -120.0, z],
            orientation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            pixel_spacing: [0.5, 0.75],
            rows: 4,
            columns: 3,
            thickness: Some(2.0),
            spacing_between: None,
            gantry_tilt: None,
            bare: None,
            no_position: false,
            no_orientation: false,
        }
    }

    fn problem(slices: &mut [SliceInfo]) -> String {
        match geometry(Path::new("dir"), slices) {
            Ok(_) => panic!("expected an error"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn slices_sort_along_the_normal_and_lps_becomes_ras() {
        let mut s = vec![slice(5.0, 0.0), slice(1.0, 0.0), slice(3.0, 0.0)];
        let g = geometry(Path::new("dir"), &mut s).unwrap();
        assert_eq!(s.iter().map(|x| x.position[2]).collect::<Vec<_>>(), vec![1.0, 3.0, 5.0]);
        assert_eq!(g.shape, [3, 4, 3]);
        assert_eq!(
            g.affine,
            [[-0.75, -0.0, -0.0, 100.0], [-0.0, -0.5, -0.0, 120.0], [0.0, 0.0, 2.0, 1.0], [0.0, 0.0, 0.0, 1.0]]
        );
        assert_eq!(crate::orient::axcodes(&g.affine), "LPS");
    }

    #[test]
    fn feet_first_normal_sorts_the_other_way() {
        // Column direction flipped: the normal points to -z, so slices run from high z to low z.
        let mut s = vec![slice(1.0, 0.0), slice(3.0, 0.0)];
        for x in s.iter_mut() {
            x.orientation = [1.0, 0.0, 0.0, 0.0, -1.0, 0.0];
        }
        let g = geometry(Path::new("dir"), &mut s).unwrap();
        assert_eq!(s[0].position[2], 3.0);
        assert_eq!(g.affine[2][2], -2.0);
    }

    #[test]
    fn single_slice_uses_the_thickness() {
        let g = geometry(Path::new("dir"), &mut [slice(7.0, 0.0)]).unwrap();
        assert_eq!(g.affine[2][2], 2.0);
        assert_eq!(g.affine[2][3], 7.0);
    }

    #[test]
    fn irregular_series_are_named() {
        let msg = problem(&mut [slice(0.0, 0.0), slice(2.0, 0.0), slice(8.0, 0.0), slice(10.0, 0.0)]);
        assert!(msg.contains("missing slices: the usual spacing is 2.000 mm but there are gaps of 6.000 mm"), "{msg}");
        let msg = problem(&mut [slice(0.0, 0.0), slice(2.0, 0.0), slice(5.0, 0.0)]);
        assert!(msg.contains("uneven slice spacing: from 2.000 to 3.000 mm"), "{msg}");
        let msg = problem(&mut [slice(0.0, 0.0), slice(2.0, 0.5), slice(4.0, 1.0)]);
        assert!(msg.contains("gantry tilt: slice positions step 14.04° off the slice normal"), "{msg}");
        let msg = problem(&mut [slice(0.0, 0.0), slice(0.0, 0.0)]);
        assert!(msg.contains("two slices at the same position"), "{msg}");
        let mut odd = vec![slice(0.0, 0.0), slice(2.0, 0.0)];
        odd[1].orientation = [0.0, 1.0, 0.0, 1.0, 0.0, 0.0];
        assert!(problem(&mut odd).contains("not one stack"));
        let mut odd = vec![slice(0.0, 0.0), slice(2.0, 0.0)];
        odd[1].rows = 5;
        assert!(problem(&mut odd).contains("slice is 3×5"));
    }

    /// A bare implicit-VR little-endian CT slice (no preamble, no file meta) at z = `z` mm.
    fn bare_slice(rows: u16, columns: u16, z: u8, pixels: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        let mut put = |group: u16, element: u16, value: &[u8]| {
            out.extend(group.to_le_bytes());
            out.extend(element.to_le_bytes());
            out.extend((value.len() as u32).to_le_bytes());
            out.extend(value);
        };
        put(0x0008, 0x0060, b"CT");
        put(0x0020, 0x000E, b"1.2.34");
        put(0x0020, 0x0032, format!("0\\0\\{z} ").as_bytes());
        put(0x0020, 0x0037, b"1\\0\\0\\0\\1\\0 ");
        put(0x0028, 0x0002, &1u16.to_le_bytes());
        put(0x0028, 0x0004, b"MONOCHROME2 ");
        put(0x0028, 0x0010, &rows.to_le_bytes());
        put(0x0028, 0x0011, &columns.to_le_bytes());
        put(0x0028, 0x0030, b"1\\1 ");
        put(0x0028, 0x0100, &16u16.to_le_bytes());
        put(0x0028, 0x0101, &16u16.to_le_bytes());
        put(0x0028, 0x0102, &15u16.to_le_bytes());
        put(0x0028, 0x0103, &1u16.to_le_bytes());
        put(0x7FE0, 0x0010, pixels);
        out
    }

    #[test]
    fn lying_element_lengths_are_errors_before_the_parser_reserves_them() {
        let dir = tempfile::tempdir().unwrap();
        let honest = bare_slice(2, 2, 0, &[1, 0, 2, 0, 3, 0, 4, 0]);
        std::fs::write(dir.path().join("0.dcm"), &honest).unwrap();
        check_element_lengths(&honest, false, false).expect("an honest data set");
        // A private element after the pixel data claims 3 GiB in a file of a few hundred bytes.
        let mut lying = honest.clone();
        lying.extend(0x7FE1u16.to_le_bytes());
        lying.extend(0x0010u16.to_le_bytes());
        lying.extend(0xC000_0000u32.to_le_bytes());
        lying.extend(b"CT abdomen");
        std::fs::write(dir.path().join("0.dcm"), &lying).unwrap();
        let e = read_series(dir.path()).expect_err("a lying length").to_string();
        assert!(e.contains("element (7FE1,0010) claims 3221225472 bytes, 10 left"), "{e}");
        // In a Part 10 file: preamble, DICM, a file meta group naming explicit VR little endian.
        let mut part10 = vec![0u8; 128];
        part10.extend(b"DICM");
        let syntax = b"1.2.840.10008.1.2.1\0";
        part10.extend([0x02, 0x00, 0x10, 0x00, b'U', b'I']);
        part10.extend((syntax.len() as u16).to_le_bytes());
        part10.extend(syntax);
        part10.extend([0x08, 0x00, 0x30, 0x10, b'L', b'O', 0xFF, 0xFF]); // a 65535-byte LO, 4 bytes there
        part10.extend(b"CT  ");
        std::fs::write(dir.path().join("0.dcm"), &part10).unwrap();
        let e = read_series(dir.path()).expect_err("a lying length").to_string();
        assert!(e.contains("element (0008,1030) claims 65535 bytes, 4 left"), "{e}");
        // Bytes that name no VR are read with a 4-byte length, as dicom-parser reads them (a fuzz
        // finding: the short-VR reading saw 4 bytes where the parser saw 540 MB).
        let mut odd = part10[..part10.len() - 12].to_vec();
        odd.extend([0x28, 0x53, 0x44, 0x00, 0x10, b'S', 0x04, 0x00]);
        odd.extend(b"1.0 ");
        std::fs::write(dir.path().join("0.dcm"), &odd).unwrap();
        let e = read_series(dir.path()).expect_err("a lying length").to_string();
        assert!(e.contains("element (5328,0044) claims 540028465 bytes"), "{e}");
        // A binary VR whose length is no whole number of values.
        let mut odd = part10[..part10.len() - 12].to_vec();
        odd.extend([0x08, 0x00, 0x16, 0x00, b'F', b'D', 26, 0x00]);
        odd.extend([0u8; 26]);
        std::fs::write(dir.path().join("0.dcm"), &odd).unwrap();
        let e = read_series(dir.path()).expect_err("an odd length").to_string();
        assert!(e.contains("element (0008,0016) of VR FD holds 26 bytes, not a whole number of 8-byte values"), "{e}");
    }

    #[test]
    fn group_fffe_is_walked_as_dicom_parser_reads_it() {
        // The fuzz finding (37 bytes, implicit VR): (FFFE,00FF) is no item but a 10-byte UN element,
        // after which dicom-parser reads (000A,0000), a UL of 4,294,836,224 bytes, and reserved them.
        let finding =
            std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../../fuzz/seeds/dicom/found-oom-fffe-not-an-item"))
                .expect("the seed");
        let e = check_element_lengths(&finding, false, false).expect_err("a lying length");
        assert_eq!(e, "element (000A,0000) claims 4294836224 bytes, 3 left in the file");
        let el =
            |g: u16, e: u16, len: u32| [g.to_le_bytes(), e.to_le_bytes()].concat().into_iter().chain(len.to_le_bytes());
        // A delimiter with a length.
        let d: Vec<u8> = el(0xFFFE, 0xE00D, 4).chain([0; 4]).collect();
        assert_eq!(check_element_lengths(&d, false, false).unwrap_err(), "delimiter (FFFE,E00D) has length 4, not 0");
        // An item of defined length whose element reaches past the item, though not past the file.
        let mut item: Vec<u8> = el(0x0008, 0x1115, 24).collect(); // Referenced Series Sequence, SQ
        item.extend(el(0xFFFE, 0xE000, 16));
        item.extend(el(0x0020, 0x000E, 12)); // Series Instance UID: 12 bytes claimed, 8 in the item
        item.extend([b'1'; 8]);
        item.extend(el(0x0010, 0x0010, 4).chain(*b"Anon"));
        let e = check_element_lengths(&item, false, false).unwrap_err();
        assert_eq!(e, "element (0020,000E) claims 12 bytes, 8 left in the sequence or item that holds it");
        // The same, honest: the walk goes on after the item.
        item[20..24].copy_from_slice(&8u32.to_le_bytes());
        check_element_lengths(&item, false, false).expect("an honest item");
        item.truncate(item.len() - 2);
        assert!(check_element_lengths(&item, false, false).unwrap_err().contains("(0010,0010) claims 4 bytes, 2 left"));
    }

    #[test]
    fn lengths_are_checked_where_dicom_object_reads_the_data_set() {
        // A fuzz finding: the file meta group's length (0002,0000) says 206 bytes, its elements take
        // 148; dicom-object follows the length, reads the data set from there and met a UL claiming
        // 805 MB that the walk from the elements' end never saw. The parser's own tokens are checked.
        let dir = tempfile::tempdir().unwrap();
        let seed = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fuzz/seeds/dicom/found-oom-805mb-walk-and-parser-apart");
        std::fs::copy(seed, dir.path().join("0.dcm")).unwrap();
        let e = read_series(dir.path()).expect_err("a lying length").to_string();
        assert!(e.contains("claims 805306368 bytes, more than the data set's"), "{e}");
    }

    #[test]
    fn lying_rows_and_columns_are_errors_not_allocations() {
        let dir = tempfile::tempdir().unwrap();
        let write = |rows, columns, pixels: &[u8]| {
            for z in 0..8u8 {
                std::fs::write(dir.path().join(format!("{z}.dcm")), bare_slice(rows, columns, z, pixels)).unwrap();
            }
        };
        write(2, 2, &[1, 0, 2, 0, 3, 0, 4, 0]);
        let v = read_series(dir.path()).unwrap();
        assert_eq!(v.volume.dims, [2, 2, 8]);
        assert_eq!(&v.volume.data[..4], &[1, 2, 3, 4]);
        // 65535 × 65535 × 8 slices would be 64 GiB of i16; each file holds 4 bytes of pixels.
        write(u16::MAX, u16::MAX, &[0; 4]);
        let msg = read_series(dir.path()).unwrap_err().to_string();
        assert!(msg.contains("0.dcm: cannot convert the pixel data"), "{msg}");
    }

    #[test]
    fn folders_without_dicom_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let msg = read_series(dir.path()).unwrap_err().to_string();
        assert!(msg.ends_with("no DICOM image slices in the folder"), "{msg}");
        std::fs::write(dir.path().join("notes.txt"), "hello").unwrap();
        let msg = read_series(dir.path()).unwrap_err().to_string();
        assert!(msg.contains("no DICOM image slices in the folder (first problem:") && msg.contains("notes.txt"));
        assert!(read_series(&dir.path().join("absent")).unwrap_err().to_string().contains("cannot list the folder"));
    }
}
