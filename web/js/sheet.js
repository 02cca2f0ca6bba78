// @ts-check
// The x–z drawing canvas, one per page (plan.js gives it its gestures' handlers; the scheduler,
// the controls and the replay draw on it).

import { XZCanvas } from "./canvas.js";
import { $ } from "./dom.js";

export const canvas = new XZCanvas($("xz"), {});
