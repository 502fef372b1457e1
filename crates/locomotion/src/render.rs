//! Frames of one env with MuJoCo's own renderer, headless: mujoco-rs opens an EGL context on
//! whatever device the system offers (Mesa's software rasteriser on a machine without a GPU),
//! and a camera follows the robot's base from behind and above, so the terrain under it is in
//! view.

use mujoco_rs::prelude::*;
use mujoco_rs::renderer::{MjRenderer, RendererError};

use crate::env::Data;
use crate::error::{Error, Result};

/// The Debian packages that provide a headless EGL context with software rendering.
pub const EGL_PACKAGES: &str = "libegl1 libegl-mesa0 libgl1-mesa-dri";

/// Where the camera sits relative to the tracked body.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraConfig {
    /// Distance from the body (m).
    pub distance: f64,
    /// Degrees above the horizon (negative looks down).
    pub elevation: f64,
    /// Degrees around the vertical axis (world frame).
    pub azimuth: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            distance: 3.0,
            elevation: -20.0,
            azimuth: 135.0,
        }
    }
}

/// Renders RGB frames of an env's `MjData`.
pub struct FrameRenderer {
    renderer: MjRenderer,
    width: usize,
    height: usize,
}

impl FrameRenderer {
    /// A `width × height` renderer for `model`, its camera tracking body `body`.
    pub fn new(
        model: &MjModel,
        body: usize,
        width: usize,
        height: usize,
        camera: CameraConfig,
    ) -> Result<Self> {
        let global = &model.vis().global;
        let (max_w, max_h) = (global.offwidth as usize, global.offheight as usize);
        if width == 0 || height == 0 || width > max_w || height > max_h {
            return Err(Error::Render(format!(
                "frame size {width}×{height} must be at least 1×1 and fit the model's offscreen buffer {max_w}×{max_h} (<visual><global offwidth offheight>)"
            )));
        }
        let mut cam = MjvCamera::new_tracking(body);
        cam.distance = camera.distance;
        cam.elevation = camera.elevation;
        cam.azimuth = camera.azimuth;
        let renderer = MjRenderer::builder()
            .width(width as u32)
            .height(height as u32)
            .camera(cam)
            .rgb(true)
            .depth(false)
            .build(model)
            .map_err(|e| {
                Error::Render(format!(
                    "no headless OpenGL (EGL) context: {} — install the Debian packages {EGL_PACKAGES}",
                    describe(&e)
                ))
            })?;
        Ok(Self {
            renderer,
            width,
            height,
        })
    }

    /// Frame width (pixels).
    pub fn width(&self) -> usize {
        self.width
    }

    /// Frame height (pixels).
    pub fn height(&self) -> usize {
        self.height
    }

    /// Renders the state in `data` and returns the frame, `width × height × 3` RGB bytes, top row
    /// first.
    pub fn render(&mut self, data: &mut Data) -> Result<&[u8]> {
        self.renderer
            .sync_data(data)
            .and_then(|_| self.renderer.render())
            .map_err(|e| Error::Render(describe(&e)))?;
        self.renderer
            .rgb_flat()
            .ok_or_else(|| Error::Render("the renderer produced no RGB frame".into()))
    }
}

fn describe(e: &RendererError) -> String {
    match std::error::Error::source(e) {
        Some(src) => format!("{e}: {src}"),
        None => e.to_string(),
    }
}
