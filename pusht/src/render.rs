//! Push-T rendering, bit for bit as gym-pusht 0.1.8 makes its `pixels` observation: pygame
//! draws the scene on a 512 x 512 surface through gym-pusht's pymunk debug-draw override, and
//! `cv2.resize` (INTER_LINEAR, uint8) shrinks it to 96 x 96. A policy trained on reference
//! images sees exactly these pixels, so the rasterisation rules are ported, not approximated:
//! Python's round-half-even for coordinates, pygame 2.6's scanline polygon fill, midpoint
//! circles, Bresenham thick lines and Wu anti-aliased lines (f32, blended on the surface), and
//! OpenCV's fixed-point bilinear arithmetic.

use super::geometry::{Point, Pose, GOAL, T_BOXES};

/// An RGB colour.
pub type Rgb = [u8; 3];

/// Side of gym-pusht's drawing surface (`pygame.Surface((512, 512))`).
pub const WINDOW_SIZE: usize = 512;
/// Side of the `pixels` observation (gym-pusht's default `observation_width/height`).
pub const OBS_SIZE: usize = 96;

/// The background (`screen.fill((255, 255, 255))`).
pub const WHITE: Rgb = [255, 255, 255];
/// pygame `LightGreen`: the goal T.
pub const GOAL_COLOUR: Rgb = [144, 238, 144];
/// pygame `LightSlateGray`: the block's 4-px edges.
pub const BLOCK_EDGE: Rgb = [119, 136, 153];
/// The block's inside: pymunk_override's `light_color`, min(1.2 * c, 255) in float32, rounded
/// half-to-even by `SpaceDebugColor.as_int` (142.8, 163.2, 183.6 -> 143, 163, 184).
pub const BLOCK_FILL: Rgb = [143, 163, 184];
/// pygame `RoyalBlue`: the agent's outer ring.
pub const AGENT_COLOUR: Rgb = [65, 105, 225];
/// `light_color(RoyalBlue)`: the agent's inner disc.
pub const AGENT_INNER: Rgb = [78, 126, 255];
/// pygame `LightGray`: the walls.
pub const WALL_COLOUR: Rgb = [211, 211, 211];
/// pymunk's default `collision_point_color`, used for contact segments.
pub const CONTACT_COLOUR: Rgb = [231, 76, 60];

/// Agent radius (gym-pusht `add_circle(space, pos, 15)`).
pub const AGENT_RADIUS: f64 = 15.0;
/// The four static wall segments in gym-pusht's order (`_setup`), radius 2.
pub const WALLS: [[Point; 2]; 4] = [
    [[5.0, 506.0], [5.0, 5.0]],
    [[5.0, 5.0], [506.0, 5.0]],
    [[506.0, 5.0], [506.0, 506.0]],
    [[5.0, 506.0], [506.0, 506.0]],
];
const WALL_RADIUS: f64 = 2.0;
/// pymunk_override's `draw_polygon` forces a radius-2 fat segment along every edge.
const EDGE_RADIUS: f64 = 2.0;

/// Python's `round()` (half to even), as `to_pygame` applies it to every coordinate.
fn py_round(v: f64) -> i32 {
    v.round_ties_even() as i32
}

/// `to_pygame` with `positive_y_is_up = False`: round both coordinates.
fn to_pygame(p: Point) -> [i32; 2] {
    [py_round(p[0]), py_round(p[1])]
}

/// A body-frame point in the world, in Chipmunk's `cpTransformPoint` operation order
/// ((a x + c y) + tx), so that ties at .5 round as the reference rounds them. `pose` is the
/// body origin (pymunk's `position`) and angle.
fn body_to_world(pose: &Pose, v: Point) -> Point {
    let (c, s) = (pose.angle.cos(), pose.angle.sin());
    [c * v[0] - s * v[1] + pose.x, s * v[0] + c * v[1] + pose.y]
}

/// pygame's `sign(x, y)`: the sign of x, or y when x is 0.
fn sign(x: i32, y: i32) -> i32 {
    if x > 0 {
        1
    } else if x < 0 {
        -1
    } else {
        y
    }
}

/// An RGB image, row-major, 3 bytes a pixel (HWC, as numpy holds gym-pusht's images).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Canvas {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
}

impl Canvas {
    /// A canvas filled with one colour.
    pub fn new(width: usize, height: usize, fill: Rgb) -> Self {
        let rgb = fill
            .iter()
            .copied()
            .cycle()
            .take(width * height * 3)
            .collect();
        Canvas { width, height, rgb }
    }

    fn inside(&self, x: i32, y: i32) -> bool {
        x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height
    }

    /// The colour at (x, y).
    pub fn pixel(&self, x: usize, y: usize) -> Rgb {
        let i = (y * self.width + x) * 3;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    /// pygame's `set_at`: one pixel, ignored outside the surface (its clip rectangle).
    pub fn set(&mut self, x: i32, y: i32, c: Rgb) {
        if self.inside(x, y) {
            let i = (y as usize * self.width + x as usize) * 3;
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    /// pygame's `drawhorzlineclip`: the pixels x1..=x2 (either order) of row y, clipped.
    fn hline(&mut self, x1: i32, y: i32, x2: i32, c: Rgb) {
        if y < 0 || y >= self.height as i32 {
            return;
        }
        let (a, b) = if x2 < x1 { (x2, x1) } else { (x1, x2) };
        let (a, b) = (a.max(0), b.min(self.width as i32 - 1));
        for x in a..=b {
            self.set(x, y, c);
        }
    }

    /// pygame's `clip_line`: clip a segment to the surface (Liang-Barsky, rounded to pixels);
    /// false when nothing of it is inside.
    fn clip_line(&self, x1: &mut i32, y1: &mut i32, x2: &mut i32, y2: &mut i32) -> bool {
        let (w, h) = (self.width as i32, self.height as i32);
        let p1 = *x1 - *x2;
        let p2 = -p1;
        let p3 = *y1 - *y2;
        let p4 = -p3;
        let q1 = *x1;
        let q2 = w - *x1;
        let q3 = *y1;
        let q4 = h - *y1;
        let (old_x1, old_y1) = (*x1, *y1);
        let (mut nmax, mut pmin) = (0.0f64, 1.0f64);
        if (p1 == 0 && q1 < 0) || (p2 == 0 && q2 < 0) || (p3 == 0 && q3 < 0) || (p4 == 0 && q4 < 0)
        {
            return false;
        }
        for (p, pn, qa, qb) in [(p1, p2, q1, q2), (p3, p4, q3, q4)] {
            if p != 0 {
                let r1 = qa as f64 / p as f64;
                let r2 = qb as f64 / pn as f64;
                if p < 0 {
                    nmax = nmax.max(r1);
                    pmin = pmin.min(r2);
                } else {
                    nmax = nmax.max(r2);
                    pmin = pmin.min(r1);
                }
            }
        }
        if nmax > pmin {
            return false;
        }
        let half_away = |v: f64| (if v < 0.0 { v - 0.5 } else { v + 0.5 }) as i32;
        *x1 = old_x1 + half_away(p2 as f64 * nmax);
        *y1 = old_y1 + half_away(p4 as f64 * nmax);
        *x2 = old_x1 + half_away(p2 as f64 * pmin);
        *y2 = old_y1 + half_away(p4 as f64 * pmin);
        true
    }

    /// pygame's one-pixel `draw_line` (Bresenham, both ends included).
    fn line1(&mut self, [mut x1, mut y1]: [i32; 2], [x2, y2]: [i32; 2], c: Rgb) {
        if x1 == x2 && y1 == y2 {
            self.set(x1, y1, c);
            return;
        }
        if y1 == y2 {
            let d = if x1 < x2 { 1 } else { -1 };
            for k in 0..=(x1 - x2).abs() {
                self.set(x1 + d * k, y1, c);
            }
            return;
        }
        if x1 == x2 {
            let d = if y1 < y2 { 1 } else { -1 };
            for k in 0..=(y1 - y2).abs() {
                self.set(x1, y1 + d * k, c);
            }
            return;
        }
        let (dx, sx) = ((x2 - x1).abs(), if x1 < x2 { 1 } else { -1 });
        let (dy, sy) = ((y2 - y1).abs(), if y1 < y2 { 1 } else { -1 });
        let mut err = (if dx > dy { dx } else { -dy }) / 2;
        while x1 != x2 || y1 != y2 {
            self.set(x1, y1, c);
            let e2 = err;
            if e2 > -dx {
                err -= dy;
                x1 += sx;
            }
            if e2 < dy {
                err += dx;
                y1 += sy;
            }
        }
        self.set(x2, y2, c);
    }

    /// `pygame.draw.line(surface, c, a, b, width)`: pygame's `draw_line_width`, a Bresenham
    /// walk that stamps a `width`-pixel run across the minor axis at every step.
    pub fn line(&mut self, a: [i32; 2], b: [i32; 2], width: i32, c: Rgb) {
        if width < 1 {
            return;
        }
        let ([mut x1, mut y1], [mut x2, mut y2]) = (a, b);
        let (end_x, end_y) = (x2, y2);
        // Thickness grows along x when the line is at least as tall as wide.
        let xinc = (x1 - x2).abs() <= (y1 - y2).abs();
        let dx = (x2 - x1).abs();
        let sx = if x1 < x2 { 1 } else { -1 };
        let dy = (y2 - y1).abs();
        let sy = if y1 < y2 { 1 } else { -1 };
        let mut err = (if dx > dy { dx } else { -dy }) / 2;
        if !self.clip_line(&mut x1, &mut y1, &mut x2, &mut y2) {
            return;
        }
        if width == 1 {
            self.line1([x1, y1], [x2, y2], c);
            return;
        }
        let (mut lt, mut rb) = if xinc {
            (x1 - (width - 1) / 2, x1 + width / 2)
        } else {
            (y1 - (width - 1) / 2, y1 + width / 2)
        };
        let (w, h) = (self.width as i32, self.height as i32);
        let inside = |x: i32, y: i32| x >= 0 && x < w && y >= 0 && y < h;
        while sign(x1 - x2, sx) != sx || sign(y1 - y2, sy) != sy {
            if xinc {
                self.hline(lt, y1, rb, c);
            } else {
                for y in lt..=rb {
                    self.set(x1, y, c);
                }
            }
            let e2 = err;
            if e2 > -dx {
                err -= dy;
                x1 += sx;
                if xinc {
                    lt += sx;
                    rb += sx;
                }
            }
            if e2 < dy {
                err += dx;
                y1 += sy;
                if !xinc {
                    lt += sy;
                    rb += sy;
                }
            }
        }
        if xinc {
            while y1 != end_y && (inside(lt, y1) || inside(rb, y1)) {
                self.hline(lt, y1, rb, c);
                let e2 = err;
                if e2 > -dx {
                    err -= dy;
                    lt += sx;
                    rb += sx;
                }
                if e2 < dy {
                    err += dx;
                    y1 += sy;
                }
            }
            self.hline(lt, y1, rb, c);
        } else {
            while x1 != end_x && (inside(x1, lt) || inside(x1, rb)) {
                for y in lt..=rb {
                    self.set(x1, y, c);
                }
                let e2 = err;
                if e2 > -dx {
                    err -= dy;
                    x1 += sx;
                }
                if e2 < dy {
                    err += dx;
                    lt += sy;
                    rb += sy;
                }
            }
            for y in lt..=rb {
                self.set(x1, y, c);
            }
        }
    }

    /// `pygame.draw.polygon(surface, c, points)` (width 0): pygame's `draw_fillpoly`. Per
    /// row, edges count from their upper end up to but not including their lower end (the
    /// bottom row counts both), crossings are truncated towards zero, and each sorted
    /// pair is filled inclusively; horizontal edges strictly between the top and bottom rows
    /// are drawn afterwards. Points are used as given (gym-pusht repeats the first at the end).
    pub fn fill_polygon(&mut self, pts: &[[i32; 2]], c: Rgb) {
        let n = pts.len();
        if n == 0 {
            return;
        }
        let miny = pts.iter().map(|p| p[1]).min().unwrap();
        let maxy = pts.iter().map(|p| p[1]).max().unwrap();
        if miny == maxy {
            let minx = pts.iter().map(|p| p[0]).min().unwrap();
            let maxx = pts.iter().map(|p| p[0]).max().unwrap();
            self.line1([minx, miny], [maxx, miny], c);
            return;
        }
        let mut xs = Vec::with_capacity(n);
        for y in miny..=maxy {
            xs.clear();
            for i in 0..n {
                let prev = if i == 0 { n - 1 } else { i - 1 };
                let (a, b) = match pts[prev][1].cmp(&pts[i][1]) {
                    std::cmp::Ordering::Less => (pts[prev], pts[i]),
                    std::cmp::Ordering::Greater => (pts[i], pts[prev]),
                    std::cmp::Ordering::Equal => continue,
                };
                let ([x1, y1], [x2, y2]) = (a, b);
                if (y >= y1 && y < y2) || (y == maxy && y2 == maxy) {
                    // The crossing x1 + (y - y1) (x2 - x1) / (y2 - y1), truncated towards zero as a
                    // whole (floor on the canvas; -0.5 -> 0 still lights column 0).
                    let num = (y - y1) as i64 * (x2 - x1) as i64 + x1 as i64 * (y2 - y1) as i64;
                    xs.push((num / (y2 - y1) as i64) as i32);
                }
            }
            xs.sort_unstable();
            for pair in xs.chunks_exact(2) {
                self.line1([pair[0], y], [pair[1], y], c);
            }
        }
        for i in 0..n {
            let prev = if i == 0 { n - 1 } else { i - 1 };
            let y = pts[i][1];
            if miny < y && pts[prev][1] == y && y < maxy {
                self.line1([pts[i][0], y], [pts[prev][0], y], c);
            }
        }
    }

    /// `pygame.draw.circle(surface, c, centre, radius)` (width 0): pygame's
    /// `draw_circle_filled`, a midpoint circle whose spans cover x0 - r ..= x0 + r - 1 (the
    /// disc is centred on the pixel corner at the centre's top-left).
    pub fn fill_circle(&mut self, [x0, y0]: [i32; 2], radius: i32, c: Rgb) {
        if radius < 1 {
            return;
        }
        let mut f = 1 - radius;
        let mut ddf_x = 0;
        let mut ddf_y = -2 * radius;
        let mut x = 0;
        let mut y = radius;
        while x < y {
            if f >= 0 {
                y -= 1;
                ddf_y += 2;
                f += ddf_y;
            }
            x += 1;
            ddf_x += 2;
            f += ddf_x + 1;
            if f >= 0 {
                self.hline(x0 - x, y0 + y - 1, x0 + x - 1, c);
                self.hline(x0 - x, y0 - y, x0 + x - 1, c);
            }
            self.hline(x0 - y, y0 + x - 1, x0 + y - 1, c);
            self.hline(x0 - y, y0 - x, x0 + y - 1, c);
        }
    }

    /// pygame's blended anti-aliased pixel: (Uint8)(b * colour + (1 - b) * background), f32.
    fn blend(&mut self, x: i32, y: i32, c: Rgb, b: f32) {
        if !self.inside(x, y) {
            return;
        }
        let bg = self.pixel(x as usize, y as usize);
        // C's (Uint8) of the float: truncate to int, keep the low byte (the weight can fall
        // outside 0..1 where the line is clipped).
        let mix = |k: usize| (b * c[k] as f32 + (1.0 - b) * bg[k] as f32) as i32 as u8;
        self.set(x, y, [mix(0), mix(1), mix(2)]);
    }

    /// `pygame.draw.aaline(surface, c, from, to)` (blend on): pygame 2's Wu line in f32, its
    /// end pixels weighted by the covered fraction and every pixel mixed with what is below.
    pub fn aaline(&mut self, from: [f32; 2], to: [f32; 2], c: Rgb) {
        let [mut from_x, mut from_y] = from;
        let [mut to_x, mut to_y] = to;
        let mut dx = to_x - from_x;
        let mut dy = to_y - from_y;
        if (dx.abs() as f64) < 0.0001 && (dy.abs() as f64) < 0.0001 {
            let px = (from_x as f64 + 0.5).floor() as i32;
            let py = (from_y as f64 + 0.5).floor() as i32;
            self.blend(px, py, c, 1.0);
            return;
        }
        let mut clip_left = -1.0f32;
        let mut clip_right = clip_left + self.width as f32 + 1.0;
        let mut clip_top = -1.0f32;
        let mut clip_bottom = clip_top + self.height as f32 + 1.0;
        let steep = dx.abs() < dy.abs();
        if steep {
            std::mem::swap(&mut from_x, &mut from_y);
            std::mem::swap(&mut to_x, &mut to_y);
            std::mem::swap(&mut dx, &mut dy);
            std::mem::swap(&mut clip_left, &mut clip_top);
            std::mem::swap(&mut clip_right, &mut clip_bottom);
        }
        if dx < 0.0 {
            std::mem::swap(&mut from_x, &mut to_x);
            std::mem::swap(&mut from_y, &mut to_y);
            dx = -dx;
            dy = -dy;
        }
        if to_x <= clip_left || from_x >= clip_right {
            return;
        }
        let gradient = dy / dx;
        if from_x < clip_left {
            from_y += gradient * (clip_left - from_x);
            from_x = clip_left;
        }
        if to_x > clip_right {
            to_y += gradient * (clip_right - to_x);
            to_x = clip_right;
        }
        if gradient > 0.0 {
            if to_y <= clip_top || from_y >= clip_bottom {
                return;
            }
            if from_y < clip_top {
                from_x += (clip_top - from_y) / gradient;
                from_y = clip_top;
            }
            if to_y > clip_bottom {
                to_x += (clip_bottom - to_y) / gradient;
                to_y = clip_bottom;
            }
        } else {
            if from_y <= clip_top || to_y >= clip_bottom {
                return;
            }
            if to_y < clip_top {
                to_x += (clip_top - to_y) / gradient;
                to_y = clip_top;
            }
            if from_y > clip_bottom {
                from_x += (clip_bottom - from_y) / gradient;
                from_y = clip_bottom;
            }
        }
        // One row down so that truncation is floor; pixels are drawn one higher.
        from_y += 1.0;
        to_y += 1.0;
        // (x, y) in the line's own frame -> surface pixel.
        let at = |u: i32, v: i32| if steep { (v, u) } else { (u, v) };

        let mut x_start = from_x as i32;
        let mut y_end = from_y + gradient * (x_start as f32 - from_x);
        let mut intersect_y = y_end;
        if to_x > clip_left + 1.0 {
            let x_gap = (1 + x_start) as f32 - from_x;
            let mut brightness = y_end - (y_end as i32) as f32;
            let (u, v) = (x_start, y_end as i32);
            if ((y_end as i32) as f32) < y_end {
                let (px, py) = at(u, v);
                self.blend(px, py, c, brightness * x_gap);
            }
            let (px, py) = at(u, v - 1);
            brightness = 1.0 - brightness;
            self.blend(px, py, c, brightness * x_gap);
            intersect_y += gradient;
            x_start += 1;
        }
        let x_end = (to_x as f64).ceil() as i32;
        if from_x < clip_right - 1.0 {
            y_end = to_y + gradient * (x_end as f32 - to_x);
            let x_gap = (1 - x_end) as f32 + to_x;
            let mut brightness = y_end - (y_end as i32) as f32;
            let (u, v) = (x_end, y_end as i32);
            if ((y_end as i32) as f32) < y_end {
                let (px, py) = at(u, v);
                self.blend(px, py, c, brightness * x_gap);
            }
            let (px, py) = at(u, v - 1);
            brightness = 1.0 - brightness;
            self.blend(px, py, c, brightness * x_gap);
        }
        for u in x_start..x_end {
            let v = intersect_y as i32;
            let mut brightness = 1.0 - intersect_y + v as f32;
            let (px, py) = at(u, v - 1);
            self.blend(px, py, c, brightness);
            if (v as f32) < intersect_y {
                brightness = 1.0 - brightness;
                let (px, py) = at(u, v);
                self.blend(px, py, c, brightness);
            }
            intersect_y += gradient;
        }
    }

    /// pymunk_override's `draw_fat_segment`: a `round(2 r)`-wide pygame line, then, when that
    /// is wider than 2, a quad offset by (|dy|, |dx|) scaled to r (not a true normal: the
    /// override's own quirk) and two radius-`round(r)` end discs.
    pub fn fat_segment(&mut self, a: Point, b: Point, radius: f64, c: Rgb) {
        let (p1, p2) = (to_pygame(a), to_pygame(b));
        let r = py_round((radius * 2.0).max(1.0));
        self.line(p1, p2, r, c);
        if r > 2 {
            let o = [(p2[1] - p1[1]).abs(), (p2[0] - p1[0]).abs()];
            if o == [0, 0] {
                return;
            }
            let len = ((o[0] * o[0] + o[1] * o[1]) as f64).powf(0.5);
            let scale = radius / len;
            let o = [py_round(o[0] as f64 * scale), py_round(o[1] as f64 * scale)];
            let quad = [
                [p1[0] - o[0], p1[1] - o[1]],
                [p1[0] + o[0], p1[1] + o[1]],
                [p2[0] + o[0], p2[1] + o[1]],
                [p2[0] - o[0], p2[1] - o[1]],
            ];
            self.fill_polygon(&quad, c);
            let rr = py_round(radius);
            self.fill_circle(p1, rr, c);
            self.fill_circle(p2, rr, c);
        }
    }

    /// pymunk_override's `draw_polygon`: the rounded, closed polygon filled with `fill`, then a
    /// radius-2 fat segment in `edge` along every edge.
    fn poly_shape(&mut self, verts: &[Point], edge_radius: f64, fill: Rgb, edge: Rgb) {
        let mut ps: Vec<[i32; 2]> = verts.iter().map(|&v| to_pygame(v)).collect();
        ps.push(ps[0]);
        self.fill_polygon(&ps, fill);
        for i in 0..verts.len() {
            self.fat_segment(verts[i], verts[(i + 1) % verts.len()], edge_radius, edge);
        }
    }

    /// A filled disc at a world point, rounded as pymunk_override rounds (for overlays such as
    /// an evaluation GIF's action markers).
    pub fn disc(&mut self, centre: Point, radius: f64, c: Rgb) {
        self.fill_circle(to_pygame(centre), py_round(radius), c);
    }

    /// A polyline through world points, `width` pixels wide (`pygame.draw.lines` on rounded
    /// points), e.g. a planned action sequence on the 512 canvas.
    pub fn polyline(&mut self, pts: &[Point], width: i32, c: Rgb) {
        for w in pts.windows(2) {
            self.line(to_pygame(w[0]), to_pygame(w[1]), width, c);
        }
    }
}

/// The debug-draw segment Chipmunk makes for one contact (`cpSpaceDebugDraw`): from
/// `point_a - 2 n` to `point_b + 2 n`, with the arbiter's points and normal.
pub fn contact_segment(point_a: Point, point_b: Point, normal: Point) -> [Point; 2] {
    [
        [point_a[0] - 2.0 * normal[0], point_a[1] - 2.0 * normal[1]],
        [point_b[0] + 2.0 * normal[0], point_b[1] + 2.0 * normal[1]],
    ]
}

/// gym-pusht's `_draw` on a `size` x `size` canvas (512 is the reference; other sizes scale
/// the world and are only approximately pygame's). `agent` is the agent's position, `block`
/// the block's body origin (pymunk's `position`, not the centre of gravity) and angle.
pub fn render_canvas(agent: Point, block: &Pose, size: usize) -> Canvas {
    render_canvas_with_contacts(agent, block, &[], size)
}

/// [`render_canvas`] plus the contact segments pymunk's debug draw adds after a physics step
/// that left arbiters (red anti-aliased lines, see [`contact_segment`]); gym-pusht draws them
/// too because its DrawOptions keeps the DRAW_COLLISION_POINTS flag.
pub fn render_canvas_with_contacts(
    agent: Point,
    block: &Pose,
    contacts: &[[Point; 2]],
    size: usize,
) -> Canvas {
    let k = size as f64 / WINDOW_SIZE as f64;
    let sc = |p: Point| [p[0] * k, p[1] * k];
    let mut cv = Canvas::new(size, size, WHITE);
    // Goal T: plain pygame polygons, no edges.
    for b in &T_BOXES {
        let mut ps: Vec<[i32; 2]> = b
            .iter()
            .map(|&v| to_pygame(sc(body_to_world(&GOAL, v))))
            .collect();
        ps.push(ps[0]);
        cv.fill_polygon(&ps, GOAL_COLOUR);
    }
    // Then space.debug_draw in Chipmunk's shape order: the dynamic index (bar, stem, agent:
    // hash ids 5, 6, 4 in a 5-bin set) before the static one (the walls in order).
    for b in &T_BOXES {
        let verts: Vec<Point> = b.iter().map(|&v| sc(body_to_world(block, v))).collect();
        cv.poly_shape(&verts, EDGE_RADIUS * k, BLOCK_FILL, BLOCK_EDGE);
    }
    let a = to_pygame(sc(agent));
    cv.fill_circle(a, py_round(AGENT_RADIUS * k), AGENT_COLOUR);
    cv.fill_circle(a, py_round(AGENT_RADIUS * k - 4.0 * k), AGENT_INNER);
    for w in &WALLS {
        cv.fat_segment(sc(w[0]), sc(w[1]), WALL_RADIUS * k, WALL_COLOUR);
    }
    for seg in contacts {
        let (p, q) = (to_pygame(sc(seg[0])), to_pygame(sc(seg[1])));
        cv.aaline(
            [p[0] as f32, p[1] as f32],
            [q[0] as f32, q[1] as f32],
            CONTACT_COLOUR,
        );
    }
    cv
}

/// OpenCV's bilinear coefficients along one axis for uint8 (`resize`, INTER_LINEAR): the
/// source coordinate (d + 0.5) * scale - 0.5 computed in f64 and stored as f32, its floor as
/// the first tap, and both weights rounded half-to-even to 11-bit fixed point. `clamp` is the
/// horizontal rule (taps outside pinned to the edge with weight (2048, 0)); vertically OpenCV
/// keeps the raw weights and clips the row indices instead.
fn resize_taps(src: usize, dst: usize, clamp: bool) -> Vec<(i64, [i32; 2])> {
    let scale = 1.0 / (dst as f64 / src as f64);
    (0..dst)
        .map(|d| {
            let f = ((d as f64 + 0.5) * scale - 0.5) as f32;
            let mut s = f.floor() as i64;
            let mut f = f - s as f32;
            if clamp && s < 0 {
                (s, f) = (0, 0.0);
            }
            if clamp && s >= src as i64 - 1 {
                (s, f) = (src as i64 - 1, 0.0);
            }
            let w = |v: f32| (v * 2048.0).round_ties_even() as i32;
            (s, [w(1.0 - f), w(f)])
        })
        .collect()
}

/// `cv2.resize(img, (width, height))` on a uint8 RGB image, bit for bit: horizontal taps in
/// exact integers, then OpenCV's vertical fixed-point step as its SIMD kernel (and its scalar
/// tail, which matches it) computes it: ((h0 >> 4) * b0 >> 16) + ((h1 >> 4) * b1 >> 16),
/// rounded with + 2 >> 2 and saturated.
pub fn resize_linear(src: &Canvas, width: usize, height: usize) -> Canvas {
    let (sw, sh) = (src.width, src.height);
    assert!(sw > 0 && sh > 0, "resize of an empty image");
    let xt = resize_taps(sw, width, true);
    let yt = resize_taps(sh, height, false);
    let hrow = |y: usize| -> Vec<i32> {
        let row = &src.rgb[y * sw * 3..(y + 1) * sw * 3];
        let mut out = Vec::with_capacity(width * 3);
        for &(s, [a0, a1]) in &xt {
            let s0 = s as usize;
            let s1 = (s0 + 1).min(sw - 1);
            for ch in 0..3 {
                out.push(row[s0 * 3 + ch] as i32 * a0 + row[s1 * 3 + ch] as i32 * a1);
            }
        }
        out
    };
    let rows: Vec<Vec<i32>> = (0..sh).map(hrow).collect();
    let mut dst = Canvas::new(width, height, [0; 3]);
    let clip = |r: i64| r.clamp(0, sh as i64 - 1) as usize;
    for (dy, &(s, [b0, b1])) in yt.iter().enumerate() {
        let (r0, r1) = (&rows[clip(s)], &rows[clip(s + 1)]);
        let out = &mut dst.rgb[dy * width * 3..(dy + 1) * width * 3];
        for x in 0..width * 3 {
            let v = (((r0[x] >> 4) * b0) >> 16) + (((r1[x] >> 4) * b1) >> 16);
            out[x] = ((v + 2) >> 2).clamp(0, 255) as u8;
        }
    }
    dst
}

/// gym-pusht's `pixels` observation: the 512 canvas resized to `size` x `size`, HWC RGB u8.
pub fn render_observation(agent: Point, block: &Pose, size: usize) -> Vec<u8> {
    render_observation_with_contacts(agent, block, &[], size)
}

/// [`render_observation`] with contact segments (see [`render_canvas_with_contacts`]).
pub fn render_observation_with_contacts(
    agent: Point,
    block: &Pose,
    contacts: &[[Point; 2]],
    size: usize,
) -> Vec<u8> {
    let canvas = render_canvas_with_contacts(agent, block, contacts, WINDOW_SIZE);
    resize_linear(&canvas, size, size).rgb
}
