//! The pinhole camera: projection, unprojection, and rendered depth and segmentation images.

use nalgebra::{Isometry3, Matrix4, Point2, Point3, UnitQuaternion, Vector3, Vector4};
use rand::Rng;

use crate::error::{SensorError, buffer, finite, interval, positive};
use crate::scene3d::RayCast3d;
use crate::sensor::{GaussianNoise, Sensor, UpdateClock};
use crate::state::BodyState;

/// The most pixels a [`CameraConfig`] may have: 2^26, an 8192 × 8192 image.
pub const MAX_CAMERA_PIXELS: usize = 1 << 26;

/// How the sensor's aspect ratio meets the image's when they differ (the paper's 3.68 × 2.76 mm
/// sensor is 4:3, its 1280 × 720 image 16:9).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum SensorFit {
    /// The paper's relations as written: the frustum from the sensor's width and height, stretched
    /// onto the image (pixels are not square when the aspect ratios differ).
    #[default]
    Stretch,
    /// Keep the sensor height (vertical field of view 2·atan(s_y / 2f) = 48.83° for the paper's
    /// numbers) and widen or narrow the frustum to the image's aspect: square pixels, as Unity's
    /// physical camera with vertical gate fit renders.
    Vertical,
    /// Keep the sensor width (horizontal field of view 2·atan(s_x / 2f) = 62.4°) and fit the height
    /// to the image's aspect: square pixels.
    Horizontal,
}

/// Radial lens distortion (Brown's model): a point at radius r in the normalised image plane moves
/// to r·(1 + k1·r² + k2·r⁴).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct RadialDistortion {
    /// Second-order coefficient (negative: barrel distortion).
    pub k1: f64,
    /// Fourth-order coefficient.
    pub k2: f64,
}

impl RadialDistortion {
    fn factor(&self, x: f64, y: f64) -> f64 {
        let r2 = x * x + y * y;
        1.0 + r2 * (self.k1 + r2 * self.k2)
    }
}

/// The parameters of a [`PinholeCamera`].
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct CameraConfig {
    /// Focal length f, m.
    pub focal_length: f64,
    /// Sensor width s_x, m.
    pub sensor_width: f64,
    /// Sensor height s_y, m.
    pub sensor_height: f64,
    /// Image width, pixels.
    pub image_width: u32,
    /// Image height, pixels.
    pub image_height: u32,
    /// Near clipping plane N, m.
    pub near: f64,
    /// Far clipping plane F, m.
    pub far: f64,
    /// How the sensor is fitted to the image.
    pub fit: SensorFit,
    /// Optional radial lens distortion.
    pub distortion: Option<RadialDistortion>,
    /// ^vT_c: the camera frame in the vehicle frame. The camera frame follows the vehicle's
    /// convention: x along the optical axis, y left, z up.
    pub mount: Isometry3<f64>,
    /// Frames per second (`f64::INFINITY` for every update).
    pub rate_hz: f64,
}

impl CameraConfig {
    /// The paper's camera: f = 3.04 mm, sensor 3.68 × 2.76 mm, 1280 × 720 pixels, N = 0.01 m,
    /// F = 1000 m, [`SensorFit::Stretch`], no distortion, mounted as on the F1TENTH twin at
    /// (−0.015, 0, 0.15) m pitched 10° down (PARAMETERS.md), a frame on every update (the frame rate
    /// is not published). PARAMETERS.md gives a "horizontal FOV 48.83°": that is the vertical
    /// one of these numbers, 2·atan(2.76 / (2·3.04)); the horizontal is 2·atan(3.68 / (2·3.04)) =
    /// 62.4°.
    pub fn autodrive() -> Self {
        CameraConfig {
            focal_length: 3.04e-3,
            sensor_width: 3.68e-3,
            sensor_height: 2.76e-3,
            image_width: 1280,
            image_height: 720,
            near: 0.01,
            far: 1000.0,
            fit: SensorFit::Stretch,
            distortion: None,
            mount: Isometry3::from_parts(
                Vector3::new(-0.015, 0.0, 0.15).into(),
                // A positive rotation about +y (left) tips the optical axis down.
                UnitQuaternion::from_euler_angles(0.0, 10f64.to_radians(), 0.0),
            ),
            rate_hz: f64::INFINITY,
        }
    }

    /// The same camera with a different image size (for quick renders).
    pub fn with_resolution(self, width: u32, height: u32) -> Self {
        CameraConfig {
            image_width: width,
            image_height: height,
            ..self
        }
    }

    /// Checks the configuration.
    pub fn validate(&self) -> Result<(), SensorError> {
        positive("focal_length", self.focal_length)?;
        positive("sensor_width", self.sensor_width)?;
        positive("sensor_height", self.sensor_height)?;
        if self.image_width == 0 {
            return Err(SensorError::Zero {
                name: "image_width",
            });
        }
        if self.image_height == 0 {
            return Err(SensorError::Zero {
                name: "image_height",
            });
        }
        let pixels = u64::from(self.image_width) * u64::from(self.image_height);
        let pixels = usize::try_from(pixels).unwrap_or(usize::MAX);
        if pixels > MAX_CAMERA_PIXELS {
            return Err(SensorError::TooLarge {
                name: "image_width x image_height",
                value: pixels,
                max: MAX_CAMERA_PIXELS,
            });
        }
        positive("near", self.near)?;
        interval("near..far", self.near, self.far)?;
        if let Some(d) = self.distortion {
            finite("k1", d.k1)?;
            finite("k2", d.k2)?;
        }
        for value in self
            .mount
            .translation
            .vector
            .iter()
            .chain(self.mount.rotation.coords.iter())
        {
            finite("mount", *value)?;
        }
        UpdateClock::new(self.rate_hz)?;
        Ok(())
    }
}

/// The view frustum on the near plane, m: the paper's (L, R, T, B) with N and F.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frustum {
    /// Left edge L.
    pub left: f64,
    /// Right edge R.
    pub right: f64,
    /// Bottom edge B.
    pub bottom: f64,
    /// Top edge T.
    pub top: f64,
    /// Near plane N.
    pub near: f64,
    /// Far plane F.
    pub far: f64,
}

/// Where a world point lands in the image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// Pixel coordinates (u to the right, v down; (0, 0) is the top-left corner of the top-left
    /// pixel, whose centre is (0.5, 0.5)).
    pub pixel: Point2<f64>,
    /// Normalised device coordinates after the perspective division (in [-1, 1]³ inside the
    /// frustum; z = -1 on the near plane, +1 on the far plane).
    pub ndc: Point3<f64>,
    /// Depth along the optical axis, m.
    pub depth: f64,
}

impl Projection {
    /// Whether the point is inside the view frustum (in the image and between N and F).
    pub fn in_frustum(&self) -> bool {
        self.ndc.iter().all(|c| (-1.0..=1.0).contains(c))
    }
}

/// A rendered frame: a depth image and a segmentation image, row-major from the top-left pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraImage {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Depth along the optical axis per pixel, m (`f32::INFINITY` where nothing is hit before F).
    pub depth: Vec<f32>,
    /// Label of the object seen per pixel (0 where nothing is hit).
    pub labels: Vec<u16>,
}

impl CameraImage {
    /// A blank image of the camera's size (allocate once, render into it repeatedly).
    pub fn new(camera: &PinholeCamera) -> Self {
        let (width, height) = (camera.config.image_width, camera.config.image_height);
        let pixels = width as usize * height as usize;
        CameraImage {
            width,
            height,
            depth: vec![f32::INFINITY; pixels],
            labels: vec![0; pixels],
        }
    }
}

/// What a camera looks at: the vehicle's state and the 3D scene.
#[derive(Debug, Clone, Copy)]
pub struct CameraTruth<'a, S: ?Sized> {
    /// The vehicle's true state (only its pose is used).
    pub state: &'a BodyState,
    /// The scene to render.
    pub scene: &'a S,
}

/// The pinhole camera of the paper's "Sensor Models".
///
/// A world point p goes to clip coordinates c = C·p with C = P·V·W: W the object's model matrix
/// (identity for points already in the world frame), V the view matrix from the camera pose ^wT_c,
/// and P the perspective projection from the frustum (L, R, T, B, N, F), where (paper)
/// L = −N·s_x/(2f), R = N·s_x/(2f), B = −N·s_y/(2f), T = N·s_y/(2f) (see [`SensorFit`] for the
/// square-pixel variants). The perspective division c/c_w gives normalised device coordinates, and
/// the viewport transform pixels: u = (x_ndc + 1)/2·W_px, v = (1 − y_ndc)/2·H_px.
///
/// Matrices use the OpenGL conventions (eye looks down −z, y up, x right); V maps the camera frame
/// (x forward, y left, z up, as the vehicle) to that eye frame. With distortion on, the normalised
/// image coordinates (x/−z, y/−z) are distorted between the perspective division and the viewport.
#[derive(Debug, Clone, PartialEq)]
pub struct PinholeCamera {
    config: CameraConfig,
    frustum: Frustum,
    projection: Matrix4<f64>,
    clock: UpdateClock,
    image: Option<CameraImage>,
    depth_noise: Option<GaussianNoise>,
}

/// Camera frame (x forward, y left, z up) to OpenGL eye frame (x right, y up, looking down −z).
fn camera_to_eye() -> Matrix4<f64> {
    Matrix4::new(
        0.0, -1.0, 0.0, 0.0, //
        0.0, 0.0, 1.0, 0.0, //
        -1.0, 0.0, 0.0, 0.0, //
        0.0, 0.0, 0.0, 1.0,
    )
}

impl PinholeCamera {
    /// A camera for a checked `config`.
    pub fn new(config: CameraConfig) -> Result<Self, SensorError> {
        config.validate()?;
        let frustum = Self::frustum_of(&config);
        Ok(PinholeCamera {
            config,
            frustum,
            projection: Self::projection_of(&frustum),
            clock: UpdateClock::new(config.rate_hz)?,
            image: None,
            depth_noise: None,
        })
    }

    /// With Gaussian noise on each rendered depth, m, as [`Sensor::update`] takes frames (pixels
    /// that hit nothing stay infinite; noisy depths are clamped to [near, far]). Labels are exact,
    /// and [`PinholeCamera::render_into`] stays a noise-free render.
    pub fn with_depth_noise(mut self, noise: GaussianNoise) -> Self {
        self.depth_noise = Some(noise);
        self
    }

    /// The configuration.
    pub fn config(&self) -> &CameraConfig {
        &self.config
    }

    /// The frustum (L, R, T, B, N, F), m.
    pub fn frustum(&self) -> Frustum {
        self.frustum
    }

    /// Horizontal and vertical fields of view, rad: 2·atan(R/N) and 2·atan(T/N).
    pub fn field_of_view(&self) -> (f64, f64) {
        let f = &self.frustum;
        (
            2.0 * (f.right / f.near).atan(),
            2.0 * (f.top / f.near).atan(),
        )
    }

    fn frustum_of(config: &CameraConfig) -> Frustum {
        let n = config.near;
        let aspect = f64::from(config.image_width) / f64::from(config.image_height);
        let half_width = n * config.sensor_width / (2.0 * config.focal_length);
        let half_height = n * config.sensor_height / (2.0 * config.focal_length);
        let (right, top) = match config.fit {
            SensorFit::Stretch => (half_width, half_height),
            SensorFit::Vertical => (half_height * aspect, half_height),
            SensorFit::Horizontal => (half_width, half_width / aspect),
        };
        Frustum {
            left: -right,
            right,
            bottom: -top,
            top,
            near: n,
            far: config.far,
        }
    }

    /// P, the OpenGL perspective matrix of a frustum:
    /// [2N/(R−L), 0, (R+L)/(R−L), 0; 0, 2N/(T−B), (T+B)/(T−B), 0; 0, 0, −(F+N)/(F−N), −2FN/(F−N);
    /// 0, 0, −1, 0].
    fn projection_of(f: &Frustum) -> Matrix4<f64> {
        let (l, r, b, t, n, far) = (f.left, f.right, f.bottom, f.top, f.near, f.far);
        Matrix4::new(
            2.0 * n / (r - l),
            0.0,
            (r + l) / (r - l),
            0.0,
            0.0,
            2.0 * n / (t - b),
            (t + b) / (t - b),
            0.0,
            0.0,
            0.0,
            -(far + n) / (far - n),
            -2.0 * far * n / (far - n),
            0.0,
            0.0,
            -1.0,
            0.0,
        )
    }

    /// P, the projection matrix.
    pub fn projection_matrix(&self) -> &Matrix4<f64> {
        &self.projection
    }

    /// ^wT_c = ^wT_v · ^vT_c for a vehicle at `vehicle_pose`.
    pub fn camera_pose(&self, vehicle_pose: &Isometry3<f64>) -> Isometry3<f64> {
        vehicle_pose * self.config.mount
    }

    /// V, the view matrix for a camera at `camera_pose` (^wT_c): world to OpenGL eye coordinates,
    /// V = G·(^wT_c)⁻¹ with G the fixed change from the camera frame to the eye frame.
    pub fn view_matrix(&self, camera_pose: &Isometry3<f64>) -> Matrix4<f64> {
        camera_to_eye() * camera_pose.inverse().to_homogeneous()
    }

    /// C = P·V·W for an object whose model transform (object to world) is `model`.
    pub fn clip_matrix(
        &self,
        camera_pose: &Isometry3<f64>,
        model: &Isometry3<f64>,
    ) -> Matrix4<f64> {
        self.projection * self.view_matrix(camera_pose) * model.to_homogeneous()
    }

    /// Projects a world point, or `None` if it is not in front of the camera (depth <= 0).
    pub fn project(&self, camera_pose: &Isometry3<f64>, point: &Point3<f64>) -> Option<Projection> {
        let clip = self.projection * self.view_matrix(camera_pose) * point.to_homogeneous();
        self.finish_projection(&clip)
    }

    /// The perspective division, optional distortion and viewport transform of clip coordinates.
    fn finish_projection(&self, clip: &Vector4<f64>) -> Option<Projection> {
        let depth = clip.w; // −z_eye, the distance along the optical axis
        if depth.is_nan() || depth <= 0.0 {
            return None;
        }
        let mut ndc = Point3::new(clip.x / depth, clip.y / depth, clip.z / depth);
        if let Some(distortion) = self.config.distortion {
            let (x, y) = self.ndc_to_normalized(ndc.x, ndc.y);
            let factor = distortion.factor(x, y);
            (ndc.x, ndc.y) = self.normalized_to_ndc(x * factor, y * factor);
        }
        Some(Projection {
            pixel: self.ndc_to_pixel(ndc.x, ndc.y),
            ndc,
            depth,
        })
    }

    /// NDC to the normalised image plane (x_eye/−z_eye, y_eye/−z_eye): the inverse of
    /// [`Self::normalized_to_ndc`].
    fn ndc_to_normalized(&self, x: f64, y: f64) -> (f64, f64) {
        let p = &self.projection;
        ((x + p[(0, 2)]) / p[(0, 0)], (y + p[(1, 2)]) / p[(1, 1)])
    }

    /// The normalised image plane to NDC: with w_clip = −z_eye, x_ndc = (P₀₀·x_eye + P₀₂·z_eye) /
    /// −z_eye = P₀₀·x_n − P₀₂ (and likewise y). P₀₂ and P₁₂ are 0 for the symmetric frustum every
    /// fit builds, but the signs are kept right for an off-centre one.
    fn normalized_to_ndc(&self, x: f64, y: f64) -> (f64, f64) {
        let p = &self.projection;
        (x * p[(0, 0)] - p[(0, 2)], y * p[(1, 1)] - p[(1, 2)])
    }

    fn ndc_to_pixel(&self, x: f64, y: f64) -> Point2<f64> {
        Point2::new(
            0.5 * (x + 1.0) * f64::from(self.config.image_width),
            0.5 * (1.0 - y) * f64::from(self.config.image_height),
        )
    }

    fn pixel_to_ndc(&self, pixel: &Point2<f64>) -> (f64, f64) {
        (
            2.0 * pixel.x / f64::from(self.config.image_width) - 1.0,
            1.0 - 2.0 * pixel.y / f64::from(self.config.image_height),
        )
    }

    /// The undistorted normalised image coordinates of a pixel (inverting the distortion by
    /// fixed-point iteration).
    fn pixel_to_normalized(&self, pixel: &Point2<f64>) -> (f64, f64) {
        let (x, y) = self.pixel_to_ndc(pixel);
        let (xd, yd) = self.ndc_to_normalized(x, y);
        match self.config.distortion {
            None => (xd, yd),
            Some(distortion) => {
                let (mut xu, mut yu) = (xd, yd);
                for _ in 0..50 {
                    let factor = distortion.factor(xu, yu);
                    let (nx, ny) = (xd / factor, yd / factor);
                    let converged = (nx - xu).abs() + (ny - yu).abs() < 1e-15;
                    (xu, yu) = (nx, ny);
                    if converged {
                        break;
                    }
                }
                (xu, yu)
            }
        }
    }

    /// The world point seen at `pixel` at `depth` m along the optical axis.
    pub fn unproject(
        &self,
        camera_pose: &Isometry3<f64>,
        pixel: &Point2<f64>,
        depth: f64,
    ) -> Point3<f64> {
        let (x, y) = self.pixel_to_normalized(pixel);
        // Eye (x_n·d, y_n·d, −d) in the camera frame (x forward, y left, z up).
        camera_pose * Point3::new(depth, -x * depth, y * depth)
    }

    /// The ray through `pixel`: the camera origin and the direction (world frame) scaled so that
    /// its component along the optical axis is 1 (a point at depth d is origin + d·direction).
    pub fn pixel_ray(
        &self,
        camera_pose: &Isometry3<f64>,
        pixel: &Point2<f64>,
    ) -> (Point3<f64>, Vector3<f64>) {
        let (x, y) = self.pixel_to_normalized(pixel);
        let direction = camera_pose.rotation * Vector3::new(1.0, -x, y);
        (Point3::from(camera_pose.translation.vector), direction)
    }

    /// Renders a depth and a segmentation image of `scene` from `camera_pose` by casting one ray
    /// through each pixel centre, clipped to the near and far planes.
    pub fn render_into<S: RayCast3d + ?Sized>(
        &self,
        camera_pose: &Isometry3<f64>,
        scene: &S,
        image: &mut CameraImage,
    ) -> Result<(), SensorError> {
        let (width, height) = (self.config.image_width, self.config.image_height);
        let pixels = width as usize * height as usize;
        buffer("depth", pixels, image.depth.len())?;
        buffer("labels", pixels, image.labels.len())?;
        image.width = width;
        image.height = height;
        let (near, far) = (self.config.near, self.config.far);
        for row in 0..height {
            for column in 0..width {
                let pixel = Point2::new(f64::from(column) + 0.5, f64::from(row) + 0.5);
                let (origin, direction) = self.pixel_ray(camera_pose, &pixel);
                let length = direction.norm();
                let unit = direction / length;
                let start = origin + direction * near;
                let index = row as usize * width as usize + column as usize;
                match scene.cast_ray_3d(start, unit, (far - near) * length) {
                    Some(hit) => {
                        image.depth[index] = (near + hit.distance / length) as f32;
                        image.labels[index] = hit.label;
                    }
                    None => {
                        image.depth[index] = f32::INFINITY;
                        image.labels[index] = 0;
                    }
                }
            }
        }
        Ok(())
    }
}

impl<S: RayCast3d + ?Sized> Sensor<CameraTruth<'_, S>> for PinholeCamera {
    type Measurement<'s> = &'s CameraImage;

    fn clock(&self) -> &UpdateClock {
        &self.clock
    }

    fn clock_mut(&mut self) -> &mut UpdateClock {
        &mut self.clock
    }

    /// Renders a frame into the camera's own image (allocated on the first frame only), with the
    /// depth noise if one is set.
    fn measure<R: Rng + ?Sized>(
        &mut self,
        truth: &CameraTruth<'_, S>,
        rng: &mut R,
    ) -> &CameraImage {
        let mut image = self.image.take().unwrap_or_else(|| CameraImage::new(self));
        let camera_pose = self.camera_pose(&truth.state.pose);
        // The image has the camera's size by construction, so rendering cannot fail.
        let _ = self.render_into(&camera_pose, truth.scene, &mut image);
        if let Some(noise) = self.depth_noise {
            let (near, far) = (self.config.near as f32, self.config.far as f32);
            for depth in image.depth.iter_mut().filter(|d| d.is_finite()) {
                *depth = (*depth + noise.sample(rng) as f32).clamp(near, far);
            }
        }
        self.image.insert(image)
    }
}
