"""Recurrent multilayer perceptron of the paper's Fig. 3, with RTRL derivatives.

Network, at sample n (x already scaled to O(1) by the caller):

    z(n)  = [x(n); h1(n-1); 1]                    input of hidden layer 1
    h1(n) = tanh(W1 z(n))                         hidden layer 1, recurrent (n1 neurons)
    h2(n) = tanh(W2 [h1(n); 1])                   hidden layer 2, feed-forward (n2 neurons)
    y(n)  = s_out * w3 . [h2(n); 1]               one linear output, in N.m

The output scale s_out (N.m) lets the weights stay O(1) while the torque residual
the network learns is O(0.01-0.1) N.m; it is a fixed constant, not a weight.

Flat weight vector (the single source of the weights; ``w`` below), row-major blocks:

    w[0 : N1]            W1, shape (n1, nz), nz = n_inputs + n1 + 1; row j holds the
                         weights into hidden-1 neuron j: columns [0, n_inputs) from x,
                         [n_inputs, n_inputs + n1) from h1(n-1), the last one the bias
    w[N1 : N1 + N2]      W2, shape (n2, n1 + 1); row i into hidden-2 neuron i:
                         columns [0, n1) from h1(n), the last one the bias
    w[N1 + N2 : N]       w3, shape (n2 + 1,): [0, n2) from h2(n), the last one the bias

with N1 = n1 nz, N2 = n2 (n1 + 1), N = N1 + N2 + n2 + 1. Because every neuron's
incoming weights are one row, the node-decoupled groups of the DEKF are contiguous
slices: one per hidden-1 neuron, one per hidden-2 neuron, one for the output neuron
(:attr:`RecurrentMLP.groups`, in that order).

Derivatives by real-time recurrent learning (RTRL). The DEKF needs, at every sample,
C(n) = dy(n)/dw including the effect of w on y(n) through all past hidden-1 states.
RTRL carries the sensitivity P(n) = dh1(n)/dW1 (n1 x N1) forward in time:

    P(n) = diag(1 - h1(n)^2) [E(z(n)) + W1_rec P(n-1)],   P(0) = 0
    E(z)[j, (a, b)] = delta_ja z_b                        (explicit dependence)

with W1_rec = W1[:, n_inputs : n_inputs + n1]. Then

    dy/dw3       = s_out [h2; 1]
    dy/dW2[i, :] = s_out w3_i (1 - h2_i^2) [h1; 1]
    dy/dW1       = g^T P(n),   g = W2[:, :n1]^T (s_out w3[:n2] * (1 - h2^2))

Why RTRL rather than (truncated) backpropagation through time: the paper trains
online, one sample at a time, "with no need for a history buffer"; only the hidden
outputs are carried to the next sample. RTRL keeps exactly that property: besides
h1 it carries P (n1 x N1 numbers, 360 at the default sizes), its cost per sample is
fixed (O(n1^2 N1), about 2200 multiply-adds at the defaults), and for fixed weights
the gradient is exact through the whole past (no truncation depth to tune). BPTT
would need a buffer of past inputs and states and a backward sweep per sample.
As in every online RTRL/EKF scheme, P is carried across weight updates, so after
the weights change it is the sensitivity of the trajectory actually run (the
standard approximation; it is exact whenever the weights are held).

The classes: :class:`RecurrentMLP` is the structure (sizes, layout, groups, initial
weights) plus reference forward/gradient functions that allocate freely and read
like the formulas above; :class:`RnnStream` is one running copy of the network with
its own hidden state (and, for training, its own sensitivities), stepped by the hot
path with preallocated buffers and no per-step allocation of arrays.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .errors import InputError, ModelError, ParameterError, StateError

__all__ = ["RecurrentMLP", "RnnStream"]

# the hot path calls these and ndarray.dot with the output as a positional argument: at
# these sizes a numpy call costs 0.4-0.8 us, and np.dot's dispatch and a keyword ``out``
# are a third of that (bench/bench_estimator.py)
_tanh, _mul, _sub, _add = np.tanh, np.multiply, np.subtract, np.add


class RecurrentMLP:
    """Sizes, weight layout and reference math of the recurrent network.

    Parameters
    ----------
    n_inputs, n_hidden1, n_hidden2 : int
        Number of inputs, of recurrent hidden-1 neurons, of feed-forward hidden-2 neurons.
    output_scale : float
        s_out in N.m: the network output is s_out times the linear output neuron.
    """

    def __init__(self, n_inputs: int, n_hidden1: int, n_hidden2: int, output_scale: float = 1.0):
        for name, n in (("n_inputs", n_inputs), ("n_hidden1", n_hidden1), ("n_hidden2", n_hidden2)):
            if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
                raise ParameterError(f"RecurrentMLP.{name} = {n!r} is not a positive integer")
        if not (math.isfinite(output_scale) and output_scale > 0.0):
            raise ParameterError(f"RecurrentMLP.output_scale = {output_scale!r} N.m must be finite and > 0")
        self.n_inputs = int(n_inputs)
        self.n_hidden1 = int(n_hidden1)
        self.n_hidden2 = int(n_hidden2)
        self.output_scale = float(output_scale)
        ni, n1, n2 = self.n_inputs, self.n_hidden1, self.n_hidden2
        self.nz = ni + n1 + 1  # inputs of one hidden-1 neuron
        self.n_w1 = n1 * self.nz
        self.n_w2 = n2 * (n1 + 1)
        self.n_w3 = n2 + 1
        self.n_weights = self.n_w1 + self.n_w2 + self.n_w3
        self.slice_w1 = slice(0, self.n_w1)
        self.slice_w2 = slice(self.n_w1, self.n_w1 + self.n_w2)
        self.slice_w3 = slice(self.n_w1 + self.n_w2, self.n_weights)
        groups = [slice(j * self.nz, (j + 1) * self.nz) for j in range(n1)]
        groups += [slice(self.n_w1 + i * (n1 + 1), self.n_w1 + (i + 1) * (n1 + 1)) for i in range(n2)]
        groups.append(self.slice_w3)
        self.groups: list[slice] = groups  # node-decoupled: one per neuron's incoming weights

    def __repr__(self) -> str:
        return (f"RecurrentMLP(n_inputs={self.n_inputs}, n_hidden1={self.n_hidden1}, "
                f"n_hidden2={self.n_hidden2}, output_scale={self.output_scale!r})")

    # -- layout ---------------------------------------------------------------
    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Views (W1, W2, w3) of the flat weight vector ``w`` (no copy for a contiguous w)."""
        w = np.asarray(w, dtype=float)
        if w.shape != (self.n_weights,):
            raise ParameterError(f"weight vector has shape {w.shape}; this network needs ({self.n_weights},)")
        return (w[self.slice_w1].reshape(self.n_hidden1, self.nz),
                w[self.slice_w2].reshape(self.n_hidden2, self.n_hidden1 + 1),
                w[self.slice_w3])

    def initial_weights(self, init_scale: float, seed: int) -> np.ndarray:
        """Small weights drawn uniformly from [-init_scale, init_scale) (paper: "small values
        selected from a uniform distribution"), deterministic given ``seed``."""
        rng = np.random.default_rng(seed)
        return rng.uniform(-init_scale, init_scale, self.n_weights)

    # -- reference math (allocates; for tests, the naive benchmark and clarity) --
    def output(self, w: np.ndarray, x: Sequence[float], h1_prev: np.ndarray) -> tuple[float, np.ndarray]:
        """One step: ``(y, h1)`` from weights, inputs x(n) and h1(n-1)."""
        W1, W2, w3 = self.unpack(w)
        z = np.concatenate([np.asarray(x, dtype=float), h1_prev, [1.0]])
        h1 = np.tanh(W1 @ z)
        h2 = np.tanh(W2 @ np.append(h1, 1.0))
        return float(self.output_scale * (w3 @ np.append(h2, 1.0))), h1

    def output_and_gradient(self, w: np.ndarray, x: Sequence[float], h1_prev: np.ndarray,
                            P_prev: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """One RTRL step: ``(y, h1, P, C)``.

        P_prev is dh1(n-1)/dW1 with shape (n1, N1) (zeros at the start); C = dy(n)/dw
        has shape (N,) in the flat layout.
        """
        ni, n1, n2, nz, s = self.n_inputs, self.n_hidden1, self.n_hidden2, self.nz, self.output_scale
        W1, W2, w3 = self.unpack(w)
        z = np.concatenate([np.asarray(x, dtype=float), h1_prev, [1.0]])
        h1 = np.tanh(W1 @ z)
        hb = np.append(h1, 1.0)
        h2 = np.tanh(W2 @ hb)
        bb = np.append(h2, 1.0)
        y = float(s * (w3 @ bb))
        E = np.zeros((n1, n1, nz))
        E[np.arange(n1), np.arange(n1), :] = z  # E[j, (j, b)] = z_b
        P = (1.0 - h1 ** 2)[:, None] * (E.reshape(n1, self.n_w1) + W1[:, ni:ni + n1] @ P_prev)
        d2 = s * w3[:n2] * (1.0 - h2 ** 2)  # dy/d(a2)
        g = W2[:, :n1].T @ d2  # dy/dh1(n)
        C = np.concatenate([g @ P, np.outer(d2, hb).ravel(), s * bb])
        return y, h1, P, C


class RnnStream:
    """One running copy of the network: its hidden state h1 and, if ``sensitivities``,
    its RTRL sensitivity P = dh1/dW1.

    The stream keeps views of the weight vector ``w`` it is given, so whoever owns
    ``w`` must update it in place (``w += ...``, ``w[:] = ...``), never rebind it.
    Stepping allocates no arrays: every intermediate lives in a buffer made here.

    Two input buffers take turns (numpy's cost per call, not arithmetic, is most of a
    step at these sizes, so the hot path is written in as few calls as the formulas
    allow): each holds z = [x; h1; 1], and since [h1(n); 1] is the tail of such a
    buffer, a step writes x(n) into the head of the buffer that holds h1(n-1), writes
    h1(n) = tanh(W1 z(n)) into the tail of the other one, and layer 2 reads that tail
    as [h1(n); 1]. Nothing is copied, and the state changes only when the two buffers
    trade places, so a :meth:`preview` is a step that does not trade.

    Attributes
    ----------
    h1 : ndarray, shape (n1,)
        Hidden-1 outputs of the last step (h1(n-1) for the next one); state (a view
        that moves between the two buffers: read it, do not keep it).
    P : ndarray, shape (n1, N1) or None
        dh1/dW1 of the last step; state (training streams only).
    """

    def __init__(self, net: RecurrentMLP, w: np.ndarray, *, sensitivities: bool):
        if not (isinstance(w, np.ndarray) and w.dtype == np.float64 and w.shape == (net.n_weights,)
                and w.flags.c_contiguous):
            raise ParameterError(
                f"RnnStream needs a contiguous float64 weight vector of shape ({net.n_weights},)")
        self.net = net
        ni, n1, n2, nz = net.n_inputs, net.n_hidden1, net.n_hidden2, net.nz
        self._ni, self._n1 = ni, n1
        self._s = net.output_scale
        self._W1, self._W2, self._w3 = net.unpack(w)
        self._W1_rec = self._W1[:, ni:ni + n1]  # weights from h1(n-1)
        self._W2_h = self._W2[:, :n1]  # weights from h1(n), no bias
        self._w3_h = self._w3[:n2]  # weights from h2(n), no bias
        # the two buffers z = [x; h1; 1]; per buffer: (z, x part, h1 part, [h1; 1])
        zs = np.zeros((2, nz))
        zs[:, -1] = 1.0
        self._bufs = [(z, z[:ni], z[ni:ni + n1], z[ni:]) for z in zs]
        self._k = 0  # the buffer that holds h1(n-1) in its tail (and z(n-1) in full)
        self._bb = np.zeros(n2 + 1)  # [h2(n); 1]
        self._bb[-1] = 1.0
        self._h2 = self._bb[:n2]
        self._C = None  # the output buffer of step_with_gradient, and views into it
        self._preview: tuple | None = None  # (inputs, y) of the last preview, its h1 in the other buffer
        self.sensitivities = bool(sensitivities)
        if self.sensitivities:
            self.P = np.zeros((n1, net.n_w1))
            self._M = np.zeros((n1, net.n_w1))  # scratch: E(z) + W1_rec P(n-1)
            # the (j, (j, :)) entries of M, i.e. where E(z) puts z: a strided view
            self._M_diag = np.lib.stride_tricks.as_strided(
                self._M, shape=(n1, nz), strides=((n1 + 1) * nz * 8, 8), writeable=True)
            self._d1 = np.zeros(n1)
            self._d1_col = self._d1[:, None]
            self._d2 = np.zeros(n2)
            self._d2_col = self._d2[:, None]
            self._g = np.zeros(n1)
        else:
            self.P = None

    @property
    def h1(self) -> np.ndarray:
        return self._bufs[self._k][2]

    def reset(self) -> None:
        """Hidden state (and sensitivities) to zero, as at the start."""
        self.h1[:] = 0.0
        self._preview = None
        if self.P is not None:
            self.P[:] = 0.0

    def preview(self, x: Sequence[float]) -> float:
        """The output y (N.m) that :meth:`step` with inputs ``x`` would give, without
        changing the hidden state; the next :meth:`step` with the same inputs then takes
        the new hidden state from here instead of computing it again (prediction
        streams). Whoever changes the weights in between calls :meth:`forget_preview`."""
        key = tuple(x)
        if self._preview is not None and self._preview[0] == key:
            return self._preview[1]
        y = self._forward(key)
        self._preview = (key, y)
        return y

    def forget_preview(self) -> None:
        self._preview = None

    def _forward(self, x: Sequence[float]) -> float:
        """y(n) from x(n) and the state h1(n-1); h1(n) goes to the other buffer's tail and
        x(n) to the head of this one (outside the state: the state moves in :meth:`step`)."""
        try:
            n = len(x)
        except TypeError:
            n = None
        if n != self._ni:
            raise InputError(f"network input x = {x!r} has {n} entries; this network takes n_inputs = {self._ni}")
        z, x_in, _, _ = self._bufs[self._k]
        _, _, h1, hb = self._bufs[1 - self._k]
        x_in[:] = x  # z(n) = [x(n); h1(n-1); 1]
        if not math.isfinite(x_in.dot(x_in)):
            raise InputError(
                f"network input x = {x_in.tolist()} has NaN or inf (or entries beyond 1e150); "
                "inputs must be finite and scaled to O(1)")
        h2 = self._h2
        self._W1.dot(z, h1)  # a1 = W1 z
        _tanh(h1, h1)  # h1(n) = tanh(a1)
        self._W2.dot(hb, h2)  # a2 = W2 [h1; 1]
        _tanh(h2, h2)  # h2(n) = tanh(a2)
        return self._s * float(self._w3.dot(self._bb))  # y = s_out w3 . [h2; 1]

    def step(self, x: Sequence[float]) -> float:
        """Advance one sample with inputs ``x``; returns the output y (N.m).

        On a sensitivity stream this also advances P (so that it stays the derivative
        of the hidden state actually run) but does not form dy/dw.
        """
        preview, self._preview = self._preview, None
        if preview is not None and not self.sensitivities and preview[0] == tuple(x):
            self._k = 1 - self._k  # h1(n), computed by preview(x), becomes the state
            return preview[1]
        y = self._forward(x)
        self._k = 1 - self._k
        if self.sensitivities:
            self._advance_sensitivity()
        return y

    def step_with_gradient(self, x: Sequence[float], C: np.ndarray) -> float:
        """Advance one sample; write C = dy(n)/dw (flat layout) into ``C``; return y (N.m)."""
        if self.P is None:
            raise ModelError("this stream was made without sensitivities; it cannot give dy/dw")
        self._preview = None
        y = self._forward(x)
        self._k = 1 - self._k
        self._advance_sensitivity()
        self.gradient(C)
        return y

    def gradient(self, C: np.ndarray) -> None:
        """Write C = dy(n)/dw (flat layout) into ``C`` for the sample the last
        :meth:`step` ran (a sensitivity stream): what :meth:`step_with_gradient` adds to
        :meth:`step`, for callers that need the gradient only sometimes."""
        if self.P is None:
            raise ModelError("this stream was made without sensitivities; it cannot give dy/dw")
        if C is not self._C:  # views into C, made once per output buffer
            self._bind_gradient(C)
        d2, h2 = self._d2, self._h2
        _mul(h2, h2, d2)
        _sub(1.0, d2, d2)  # 1 - h2^2
        _mul(d2, self._w3_h, d2)
        _mul(d2, self._s, d2)  # d2 = dy/da2 = s_out w3 (1 - h2^2)
        d2.dot(self._W2_h, self._g)  # g = dy/dh1 = W2_h^T d2
        self._g.dot(self.P, self._C1)  # dy/dW1 = g^T P
        _mul(self._d2_col, self._bufs[self._k][3], self._C2)  # dy/dW2 = d2 [h1; 1]^T
        _mul(self._bb, self._s, self._C3)  # dy/dw3 = s_out [h2; 1]

    def _bind_gradient(self, C: np.ndarray) -> None:
        net = self.net
        if not (isinstance(C, np.ndarray) and C.dtype == np.float64 and C.shape == (net.n_weights,)
                and C.flags.c_contiguous):
            raise ParameterError(f"gradient buffer must be a contiguous float64 array of shape ({net.n_weights},)")
        self._C = C
        self._C1 = C[net.slice_w1]
        self._C2 = C[net.slice_w2].reshape(net.n_hidden2, net.n_hidden1 + 1)
        self._C3 = C[net.slice_w3]

    def _advance_sensitivity(self) -> None:
        # P(n) = diag(1 - h1(n)^2) [E(z(n)) + W1_rec P(n-1)], after the buffers traded places
        M, d1, h1 = self._M, self._d1, self._bufs[self._k][2]
        self._W1_rec.dot(self.P, M)  # M = W1_rec P(n-1)
        _add(self._M_diag, self._bufs[1 - self._k][0], self._M_diag)  # M += E(z(n))
        _mul(h1, h1, d1)
        _sub(1.0, d1, d1)  # 1 - h1^2
        _mul(M, self._d1_col, self.P)  # P(n) = diag(1 - h1^2) M

    # -- state ------------------------------------------------------------------
    def state(self) -> dict:
        """Hidden state (and sensitivities) as plain lists of floats."""
        s = {"h1": self.h1.tolist()}
        if self.P is not None:
            s["P"] = self.P.ravel().tolist()
        return s

    def load_state(self, state: dict) -> None:
        h1 = np.asarray(state["h1"], dtype=float)
        if h1.shape != self.h1.shape:
            raise StateError(f"saved hidden state has {h1.size} values; this network has n_hidden1 = {self._n1}")
        if self.P is not None:
            if "P" not in state:
                raise StateError("saved stream has no RTRL sensitivities 'P'; it was not a training stream")
            P = np.asarray(state["P"], dtype=float)
            if P.size != self.P.size:
                raise StateError(f"saved sensitivities have {P.size} values; this network needs {self.P.size}")
            self.P[:] = P.reshape(self.P.shape)
        self.h1[:] = h1
        self._preview = None
