//! The full-rate recording of one experiment and its CSV form.

use std::io::Write;

/// Samples of one experiment at the loop rate: sample k is tick k, t = k/fs.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    /// Loop rate (Hz).
    pub sample_rate_hz: f64,
    /// Reference (µm); NaN in open loop, where the reference is the voltage itself.
    pub yr_um: Vec<f64>,
    /// Measured displacement (µm).
    pub y_um: Vec<f64>,
    /// Applied voltage (V), after limits.
    pub u_v: Vec<f64>,
}

impl Recording {
    /// An empty recording with room for `ticks` samples.
    pub fn with_capacity(sample_rate_hz: f64, ticks: usize) -> Self {
        Self {
            sample_rate_hz,
            yr_um: Vec::with_capacity(ticks),
            y_um: Vec::with_capacity(ticks),
            u_v: Vec::with_capacity(ticks),
        }
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.y_um.len()
    }

    /// No samples.
    pub fn is_empty(&self) -> bool {
        self.y_um.is_empty()
    }

    /// Append one tick.
    #[inline]
    pub fn push(&mut self, yr_um: f64, y_um: f64, u_v: f64) {
        self.yr_um.push(yr_um);
        self.y_um.push(y_um);
        self.u_v.push(u_v);
    }

    /// Times of the samples (s).
    pub fn times_s(&self) -> Vec<f64> {
        (0..self.len())
            .map(|k| k as f64 / self.sample_rate_hz)
            .collect()
    }

    /// Write the CSV of API.md: header `t_s,yr_um,y_um,u_v`, one row per tick; a reference
    /// that does not apply (open loop) is an empty field.
    pub fn write_csv(&self, out: impl Write) -> std::io::Result<()> {
        let mut w = std::io::BufWriter::with_capacity(1 << 20, out);
        writeln!(w, "t_s,yr_um,y_um,u_v")?;
        let mut buf = ryu::Buffer::new();
        for k in 0..self.len() {
            let t = k as f64 / self.sample_rate_hz;
            w.write_all(buf.format(t).as_bytes())?;
            w.write_all(b",")?;
            if self.yr_um[k].is_finite() {
                w.write_all(buf.format(self.yr_um[k]).as_bytes())?;
            }
            w.write_all(b",")?;
            w.write_all(buf.format(self.y_um[k]).as_bytes())?;
            w.write_all(b",")?;
            w.write_all(buf.format(self.u_v[k]).as_bytes())?;
            w.write_all(b"\n")?;
        }
        w.flush()
    }
}
