//! ETH3D scenes (`images/`, `dslr_calibration_undistorted/` or `rig_calibration_undistorted/`,
//! `dslr_scan_eval/scan_alignment.mlp`, `ground_truth_depth/`) and RGB images.

use crate::atomic::write_atomic;
use crate::colmap;
use crate::{IoError, Result};
use image::ImageEncoder;
use retrofit_core::{Image, Map2, SparseModel};
use std::path::{Path, PathBuf};

/// An opened ETH3D-layout scene.
#[derive(Debug, Clone)]
pub struct Eth3dScene {
    pub root: PathBuf,
    /// The folder holding the COLMAP model.
    pub calibration_dir: PathBuf,
    pub model: SparseModel,
}

/// The calibration folders tried, in order, when none is given.
pub const CALIBRATION_DIRS: [&str; 2] = [
    "dslr_calibration_undistorted",
    "rig_calibration_undistorted",
];

/// Open the scene at `root`. The model comes from `calibration` (relative to `root` if it exists
/// there, else as given) or from the first of [`CALIBRATION_DIRS`] that exists. A scene without
/// images is an [`IoError::EmptyScene`]; an image whose file is missing under `root/images/` is an
/// [`IoError::MissingFile`] naming the `images.txt` line and the missing path.
pub fn open_scene(root: &Path, calibration: Option<&Path>) -> Result<Eth3dScene> {
    let calibration_dir = match calibration {
        Some(c) if c.is_relative() && root.join(c).is_dir() => root.join(c),
        Some(c) => c.to_path_buf(),
        None => CALIBRATION_DIRS
            .iter()
            .map(|d| root.join(d))
            .find(|d| d.is_dir())
            .ok_or_else(|| IoError::MissingFile {
                path: root.to_path_buf(),
                line: None,
                what: "calibration folder",
                missing: root.join(CALIBRATION_DIRS[0]),
            })?,
    };
    let (model, lines, images_file) = if calibration_dir.join("cameras.txt").is_file() {
        let (m, l) = colmap::read_model_text_with_lines(&calibration_dir)?;
        (m, l, calibration_dir.join("images.txt"))
    } else {
        let m = colmap::read_model(&calibration_dir)?;
        (m, Default::default(), calibration_dir.join("images.bin"))
    };
    if model.images.is_empty() {
        return Err(IoError::EmptyScene {
            path: images_file,
            message: "the scene has no images".into(),
        });
    }
    let scene = Eth3dScene {
        root: root.to_path_buf(),
        calibration_dir,
        model,
    };
    for img in scene.model.images.values() {
        let p = scene.image_path(img);
        if !p.is_file() {
            return Err(IoError::MissingFile {
                path: images_file,
                line: lines.get(&img.id).copied(),
                what: "image file",
                missing: p,
            });
        }
    }
    tracing::info!(root = %root.display(), views = scene.model.images.len(), "opened ETH3D scene");
    Ok(scene)
}

impl Eth3dScene {
    /// The registered images, sorted by name.
    pub fn views(&self) -> Vec<&Image> {
        self.model.images_by_name()
    }

    /// `root/images/<NAME>`.
    pub fn image_path(&self, image: &Image) -> PathBuf {
        self.root.join("images").join(&image.name)
    }

    /// `root/dslr_scan_eval/scan_alignment.mlp`, if it exists.
    pub fn scan_alignment_path(&self) -> Option<PathBuf> {
        let p = self.root.join("dslr_scan_eval").join("scan_alignment.mlp");
        p.is_file().then_some(p)
    }

    /// The ground-truth depth of `image`, if it exists: `root/ground_truth_depth/<NAME>`, or, for
    /// ETH3D's `dslr_images_undistorted/X.JPG`, `root/ground_truth_depth/dslr_images/X.JPG`. Note
    /// that ETH3D's GT depth has the size of the *distorted* image.
    pub fn gt_depth_path(&self, image: &Image) -> Option<PathBuf> {
        let base = self.root.join("ground_truth_depth");
        let mut candidates = vec![base.join(&image.name)];
        if let Some(rest) = image.name.strip_prefix("dslr_images_undistorted/") {
            candidates.push(base.join("dslr_images").join(rest));
        }
        candidates.into_iter().find(|p| p.is_file())
    }

    /// The ground-truth depth of `image` ([`Self::gt_depth_path`]) read at its camera's size,
    /// or `None` if the scene has none for it.
    pub fn read_gt_depth(&self, image: &Image) -> Result<Option<Map2<f32>>> {
        let Some(path) = self.gt_depth_path(image) else {
            return Ok(None);
        };
        let cam = self
            .model
            .camera_of(image)
            .ok_or_else(|| IoError::InvalidValue {
                path: self.calibration_dir.join("images.txt"),
                line: None,
                message: format!(
                    "image {}: camera {} is not in cameras.txt",
                    image.name, image.camera_id
                ),
            })?;
        crate::depth::read_depth_raw(&path, cam.width as usize, cam.height as usize).map(Some)
    }
}

/// The pipeline reads a scene's views through this: the model as opened, each image read from
/// `root/images/<NAME>` when a stage needs it ([`read_image_rgb`]; errors name the file).
impl retrofit_core::ViewSource for Eth3dScene {
    fn model(&self) -> &SparseModel {
        &self.model
    }

    fn load_rgb(
        &self,
        image: &Image,
    ) -> std::result::Result<Map2<[u8; 3]>, retrofit_core::ViewSourceError> {
        Ok(read_image_rgb(&self.image_path(image))?)
    }
}

/// Where a complete JPEG's end-of-image marker ends, walking its marker segments (lengths
/// skipped, entropy-coded data scanned for the next marker); `None` if the data ends first.
/// Bytes after the marker (some cameras append data) are allowed; an embedded EXIF thumbnail's
/// marker is inside its APP1 segment and so skipped.
pub fn jpeg_end(bytes: &[u8]) -> Option<usize> {
    let n = bytes.len();
    let mut i = 2usize; // after SOI
    loop {
        // the next marker: 0xFF (and any fill 0xFF) then its code
        while i < n && bytes[i] != 0xFF {
            i += 1;
        }
        while i < n && bytes[i] == 0xFF {
            i += 1;
        }
        let &m = bytes.get(i)?;
        i += 1;
        match m {
            0xD9 => return Some(i),
            0x00 | 0x01 | 0xD0..=0xD7 => {}
            _ => {
                let len = u16::from_be_bytes([*bytes.get(i)?, *bytes.get(i + 1)?]) as usize;
                if len < 2 || i + len > n {
                    return None;
                }
                i += len;
                if m == 0xDA {
                    // entropy-coded data up to the next marker (not a stuffed 0xFF00 or RSTn)
                    loop {
                        i += bytes.get(i..)?.iter().position(|&b| b == 0xFF)?;
                        match bytes.get(i + 1)? {
                            0x00 | 0xD0..=0xD7 | 0xFF => i += 1,
                            _ => break,
                        }
                    }
                }
            }
        }
    }
}

/// Read an image (JPEG or PNG, by content) as 8-bit RGB. A JPEG that ends before its
/// end-of-image marker is an error (the decoder would fill the missing part with grey and
/// say nothing), as a truncated PNG is.
pub fn read_image_rgb(path: &Path) -> Result<Map2<[u8; 3]>> {
    let mut bytes = Vec::new();
    std::io::Read::read_to_end(&mut crate::paths::open_input(path)?, &mut bytes)
        .map_err(|e| IoError::io(path, e))?;
    let reader = image::ImageReader::new(std::io::Cursor::new(&bytes))
        .with_guessed_format()
        .map_err(|e| IoError::io(path, e))?;
    if reader.format() == Some(image::ImageFormat::Jpeg) && jpeg_end(&bytes).is_none() {
        return Err(IoError::truncated(
            path,
            None,
            format!(
                "the JPEG ends before its end-of-image marker ({} bytes; truncated file?)",
                bytes.len()
            ),
        ));
    }
    let img = reader
        .decode()
        .map_err(|e| IoError::Image {
            path: path.to_path_buf(),
            source: e,
        })?
        .into_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let raw = img.into_raw();
    let data: Vec<[u8; 3]> = raw.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    Map2::from_vec(w, h, data).map_err(|e| IoError::core(path, None, e))
}

/// Write an RGB image as PNG (`.png`) or JPEG (`.jpg`/`.jpeg`, quality 95), by extension,
/// atomically.
pub fn write_image_rgb(path: &Path, img: &Map2<[u8; 3]>) -> Result<()> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    let (Ok(w), Ok(h)) = (u32::try_from(img.width()), u32::try_from(img.height())) else {
        return Err(IoError::invalid(path, None, "image is too large"));
    };
    if w == 0 || h == 0 {
        return Err(IoError::invalid(
            path,
            None,
            format!("cannot write an empty {w}×{h} image"),
        ));
    }
    let bytes: &[u8] = bytemuck::cast_slice(img.as_slice());
    match ext.as_str() {
        "png" => write_atomic(path, |wr| {
            image::codecs::png::PngEncoder::new(wr)
                .write_image(bytes, w, h, image::ExtendedColorType::Rgb8)
                .map_err(std::io::Error::other)
        }),
        "jpg" | "jpeg" => write_atomic(path, |wr| {
            image::codecs::jpeg::JpegEncoder::new_with_quality(wr, 95)
                .write_image(bytes, w, h, image::ExtendedColorType::Rgb8)
                .map_err(std::io::Error::other)
        }),
        other => Err(IoError::invalid(
            path,
            None,
            format!("unsupported image extension {other:?} (use .png, .jpg or .jpeg)"),
        )),
    }
}
