// Floor of the hall: receives the shadows of the columns, the pedestal and the statue
// (PRT material 0 is the "floor and wall" simulation; the other objects join it as blockers).
/*PRT
PrtReceiver0 SHOrder(4) Rays(512) Spectral(1) DiffuseCoef(VertexColor)
*/

float4 main(float4 prt : COLOR0) : COLOR { return prt; }
