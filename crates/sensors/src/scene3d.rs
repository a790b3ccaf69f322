//! The 3D world as a camera sees it: labelled parry3d shapes.

use nalgebra::{Isometry3, Point3, Vector3};
use parry3d_f64::query::Ray;
use parry3d_f64::shape::SharedShape;

/// The first surface a 3D ray hits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit3d {
    /// Distance along the (unit) ray, m.
    pub distance: f64,
    /// The label of the object hit (its class in a segmentation image).
    pub label: u16,
}

/// A 3D world that answers labelled ray casts, in the world frame (m, z up).
pub trait RayCast3d {
    /// The first hit from `origin` along the unit vector `direction` within `max_distance` m, if
    /// any. An origin inside a solid hits at distance 0.
    fn cast_ray_3d(
        &self,
        origin: Point3<f64>,
        direction: Vector3<f64>,
        max_distance: f64,
    ) -> Option<Hit3d>;
}

/// One object of a [`Scene3d`].
#[derive(Clone)]
pub struct SceneObject {
    /// The object's pose in the world.
    pub pose: Isometry3<f64>,
    /// Its shape, in its own frame.
    pub shape: SharedShape,
    /// Its segmentation label (0 is conventionally the background, where rays hit nothing).
    pub label: u16,
}

impl std::fmt::Debug for SceneObject {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SceneObject")
            .field("pose", &self.pose)
            .field("shape", &self.shape.shape_type())
            .field("label", &self.label)
            .finish()
    }
}

/// A world of labelled parry3d shapes: what the camera renders depth and segmentation images of.
#[derive(Debug, Clone, Default)]
pub struct Scene3d {
    objects: Vec<SceneObject>,
}

impl Scene3d {
    /// An empty scene.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds `shape` at `pose` with `label`; returns its index.
    pub fn add(&mut self, pose: Isometry3<f64>, shape: SharedShape, label: u16) -> usize {
        self.objects.push(SceneObject { pose, shape, label });
        self.objects.len() - 1
    }

    /// Adds a box of full size `size` (m) centred at `pose`; returns its index.
    pub fn add_box(&mut self, pose: Isometry3<f64>, size: Vector3<f64>, label: u16) -> usize {
        let half = size * 0.5;
        self.add(pose, SharedShape::cuboid(half.x, half.y, half.z), label)
    }

    /// Moves object `index`; returns false if there is no such object.
    pub fn set_pose(&mut self, index: usize, pose: Isometry3<f64>) -> bool {
        match self.objects.get_mut(index) {
            Some(object) => {
                object.pose = pose;
                true
            }
            None => false,
        }
    }

    /// The objects.
    pub fn objects(&self) -> &[SceneObject] {
        &self.objects
    }
}

impl RayCast3d for Scene3d {
    fn cast_ray_3d(
        &self,
        origin: Point3<f64>,
        direction: Vector3<f64>,
        max_distance: f64,
    ) -> Option<Hit3d> {
        let ray = Ray::new(origin, direction);
        let mut best: Option<Hit3d> = None;
        for object in &self.objects {
            let limit = best.map_or(max_distance, |b| b.distance);
            if let Some(distance) = object.shape.cast_ray(&object.pose, &ray, limit, true)
                && best.is_none_or(|b| distance < b.distance)
            {
                best = Some(Hit3d {
                    distance,
                    label: object.label,
                });
            }
        }
        best
    }
}
